#include "models/kitti_cnn.h"

#include <torch/nn/functional.h>
#include <torch/torch.h>

#include "src/core/check.h"

namespace dnd::models {
namespace {

// TensorFlow "SAME" padding along one axis: total = max((ceil(n/s) - 1) s + k - n, 0), floor before.
std::pair<int64_t, int64_t> same_padding(int64_t n, int64_t kernel, int64_t stride) {
  const int64_t out = (n + stride - 1) / stride;
  const int64_t total = std::max<int64_t>((out - 1) * stride + kernel - n, 0);
  return {total / 2, total - total / 2};
}

}  // namespace

KittiSensorCnnImpl::KittiSensorCnnImpl(const KittiCnnConfig& config, int64_t image_height, int64_t image_width)
    : config_(config) {
  convs = register_module("convs", torch::nn::ModuleList());
  norms = register_module("norms", torch::nn::ModuleList());
  int64_t in = 6, h = image_height, w = image_width;
  for (size_t i = 0; i < config.channels.size(); ++i) {
    const int64_t k = config.kernels[i];
    const int64_t sh = config.strides_h[i], sw = config.strides_w[i];
    convs->push_back(torch::nn::Conv2d(torch::nn::Conv2dOptions(in, config.channels[i], k).stride({sh, sw})));
    if (config.layer_norm) {
      norms->push_back(torch::nn::LayerNorm(
          torch::nn::LayerNormOptions({config.channels[i]}).eps(config.layer_norm_eps)));
    }
    if (config.padding == "valid") {
      h = (h - k) / sh + 1;
      w = (w - k) / sw + 1;
    } else {
      h = (h + sh - 1) / sh;
      w = (w + sw - 1) / sw;
    }
    DND_CHECK(h >= 1 && w >= 1, "model.kitti_cnn: the input ", image_height, "x", image_width,
              " is too small for conv ", i, " (kernel ", k, ", ", config.padding,
              " padding); use larger kitti.data.image_* or smaller kernels");
    in = config.channels[i];
  }
  flat_features_ = in * h * w;
  dropout = register_module("dropout", torch::nn::Dropout(config.dropout));
  fc1 = register_module("fc1", torch::nn::Linear(flat_features_, config.hidden_dim));
  fc2 = register_module("fc2", torch::nn::Linear(config.hidden_dim, config.feature_dim));
  velocity_head = register_module("velocity_head", torch::nn::Linear(config.feature_dim, 2));
}

torch::Tensor KittiSensorCnnImpl::conv_block(size_t i, torch::Tensor x) {
  if (config_.padding == "same") {
    const int64_t k = config_.kernels[i];
    const auto [top, bottom] = same_padding(x.size(2), k, config_.strides_h[i]);
    const auto [left, right] = same_padding(x.size(3), k, config_.strides_w[i]);
    x = torch::nn::functional::pad(x, torch::nn::functional::PadFuncOptions({left, right, top, bottom}));
  }
  x = torch::relu(convs[i]->as<torch::nn::Conv2d>()->forward(x));
  if (config_.layer_norm) {  // over the channels of each pixel: NCHW -> NHWC -> LayerNorm -> NCHW
    x = norms[i]->as<torch::nn::LayerNorm>()->forward(x.permute({0, 2, 3, 1})).permute({0, 3, 1, 2});
  }
  return x;
}

torch::Tensor KittiSensorCnnImpl::forward(const torch::Tensor& observations) {
  DND_CHECK(observations.dim() == 4 && observations.size(1) == 6,
            "KittiSensorCnn: observations must be (B, 6, H, W), got ", observations.sizes());
  torch::Tensor x = observations;
  for (size_t i = 0; i < convs->size(); ++i) x = conv_block(i, x);
  // Flatten in NHWC order, as the TensorFlow original does.
  x = x.permute({0, 2, 3, 1}).flatten(1);
  DND_CHECK(x.size(1) == flat_features_, "KittiSensorCnn: built for ", flat_features_,
            " features, got ", x.size(1), " from an input of ", observations.sizes(),
            " (kitti.data.image_height/width must match the data)");
  x = torch::relu(fc1->forward(dropout->forward(x)));
  return torch::relu(fc2->forward(x));
}

torch::Tensor KittiSensorCnnImpl::velocities(const torch::Tensor& feature) {
  return velocity_head->forward(feature);
}

}  // namespace dnd::models
