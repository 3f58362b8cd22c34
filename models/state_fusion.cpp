#include "models/state_fusion.h"

#include <torch/torch.h>

namespace dnd::models {

StateFusionImpl::StateFusionImpl(const FusionConfig& config, int64_t feature_dim, int64_t state_dim) {
  mlp = register_module("mlp", torch::nn::Sequential());
  int64_t in = feature_dim + state_dim;
  for (size_t i = 0; i < config.hidden_dims.size(); ++i) {
    mlp->push_back(torch::nn::Linear(in, config.hidden_dims[i]));
    if (i + 1 < config.hidden_dims.size()) mlp->push_back(torch::nn::Mish());
    in = config.hidden_dims[i];
  }
  output_dim_ = in;
}

torch::Tensor StateFusionImpl::forward(const torch::Tensor& feature, const torch::Tensor& state) {
  const auto joint = torch::cat({feature, state}, 1);
  return mlp->is_empty() ? joint : mlp->forward(joint);
}

}  // namespace dnd::models
