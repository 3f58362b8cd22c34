#include "src/filters/process_models.h"

#include <torch/torch.h>

#include <vector>

#include "datasets/kitti_dataset.h"
#include "src/core/check.h"

namespace dnd::filters {

torch::Tensor ConstantVelocity::predict(const torch::Tensor& state) const {
  DND_CHECK(state.dim() == 2 && state.size(1) == 4, "ConstantVelocity::predict: state must be (B, 4) = "
            "[x, y, vx, vy], got ", state.sizes());
  return torch::cat({predict_position(state.slice(1, 0, 2), state.slice(1, 2, 4)), state.slice(1, 2, 4)}, 1);
}

torch::Tensor ConstantVelocity::predict_position(const torch::Tensor& position, const torch::Tensor& velocity) {
  return position + velocity;
}

torch::Tensor ConstantVelocity::transition_matrix() {
  auto a = torch::eye(4);
  a[0][2] = 1;
  a[1][3] = 1;
  return a;
}

torch::Tensor ConstantVelocity::through_occlusions(const torch::Tensor& truth, const torch::Tensor& velocity,
                                                   const torch::Tensor& occluded) {
  DND_CHECK(truth.dim() == 2 && truth.size(1) == 2 && occluded.dim() == 1 && occluded.size(0) == truth.size(0),
            "ConstantVelocity::through_occlusions: truth (T, 2) and occluded (T,), got ", truth.sizes(), " and ",
            occluded.sizes());
  const auto hidden = occluded.to(torch::kCPU, torch::kBool).contiguous();
  const auto flags = hidden.accessor<bool, 1>();
  std::vector<torch::Tensor> rows{truth[0].clone()};
  for (int64_t t = 1; t < truth.size(0); ++t) {
    rows.push_back(predict_position(flags[t - 1] ? rows.back() : truth[t - 1], velocity));
  }
  return torch::stack(rows, 0);
}

torch::Tensor Unicycle::predict(const torch::Tensor& state) const {
  DND_CHECK(state.dim() == 2 && state.size(1) == 5, "Unicycle::predict: state must be (B, 5) = "
            "[x, y, theta, v, omega], got ", state.sizes());
  const auto theta = state.select(1, 2), v = state.select(1, 3), omega = state.select(1, 4);
  const auto x = state.select(1, 0) + v * dt_ * torch::cos(theta);
  const auto y = state.select(1, 1) + v * dt_ * torch::sin(theta);
  return torch::stack({x, y, datasets::wrap_angle(theta + omega * dt_), v, omega}, 1);
}

}  // namespace dnd::filters
