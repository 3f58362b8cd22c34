// The KITTI task's fusion (vector level): c_t = concat(f_t, x_hat_t) (B, F + D) with f_t the sensor CNN's
// feature and x_hat_t the normalised predicted state, optionally through Linear + Mish layers
// (model.fusion.hidden_dims) -> (B, C). The disk task's fusion is image level: models/heatmap_fusion.h.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/sequential.h>

#include "src/core/config.h"

namespace dnd::models {

struct StateFusionImpl : torch::nn::Module {
  StateFusionImpl(const FusionConfig& config, int64_t feature_dim, int64_t state_dim);
  // feature (B, F), normalised predicted state (B, D) -> condition (B, output_dim()).
  torch::Tensor forward(const torch::Tensor& feature, const torch::Tensor& state);
  int64_t output_dim() const { return output_dim_; }

  torch::nn::Sequential mlp{nullptr};  // empty when model.fusion.hidden_dims is empty

 private:
  int64_t output_dim_ = 0;
};
TORCH_MODULE(StateFusion);

}  // namespace dnd::models
