// The KITTI sensor model (Kloss et al. 2021; the fusion with the state is models/state_fusion.h).
//
// KittiSensorCnn: input (B, 6, H, W) normalised [R, G, B, dR, dG, dB] (H x W = kitti.data.image_height x
// image_width, 50 x 150 for KITTI). Four conv blocks, each conv + bias -> ReLU -> LayerNorm over the channels
// of every pixel (padding "valid": none; "same": TensorFlow's, more at the end on odd sizes), flatten,
// dropout, FC hidden_dim + ReLU, FC feature_dim + ReLU = the feature f_t (B, F). `velocity_head` maps f_t
// to the normalised (v, omega) (B, 2): the sensor-alone estimate and the target of stage-0 pretraining.
// With the Kloss sizes (valid, 16 channels) the flattened features are 16 x 15 x 16 = 3840 and the model has
// 532,514 parameters.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/dropout.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>

#include "src/core/config.h"

namespace dnd::models {

struct KittiSensorCnnImpl : torch::nn::Module {
  // image_height x image_width: the input size (the first FC's width depends on it).
  KittiSensorCnnImpl(const KittiCnnConfig& config, int64_t image_height, int64_t image_width);

  torch::Tensor forward(const torch::Tensor& observations);  // (B, 6, H, W) -> f_t (B, F)
  torch::Tensor velocities(const torch::Tensor& feature);    // (B, F) -> normalised (v, omega) (B, 2)

  int64_t flat_features() const { return flat_features_; }

  torch::nn::ModuleList convs, norms;
  torch::nn::Dropout dropout{nullptr};
  torch::nn::Linear fc1{nullptr}, fc2{nullptr}, velocity_head{nullptr};

 private:
  torch::Tensor conv_block(size_t i, torch::Tensor x);
  KittiCnnConfig config_;
  int64_t flat_features_ = 0;
};
TORCH_MODULE(KittiSensorCnn);


}  // namespace dnd::models
