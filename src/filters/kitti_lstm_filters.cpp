#include "src/filters/kitti_lstm_filters.h"

#include <torch/torch.h>

#include "datasets/kitti_dataset.h"
#include "src/filters/kitti_filter_math.h"

namespace dnd::filters {

KittiLstmFilter::KittiLstmFilter(models::KittiModel model, Config config, bool dynamics, at::Generator generator)
    : KittiBaselineFilter(std::move(model), std::move(config), std::move(generator)), dynamics_(dynamics) {}

void KittiLstmFilter::begin(const torch::Tensor& initial_state, bool /*training*/) {
  const int64_t batch = initial_state.size(0), units = model_->heads->lstm_cell->options.hidden_size();
  hidden_ = torch::zeros({batch, units}, initial_state.options());
  cell_ = torch::zeros_like(hidden_);
  state_ = initial_state;
  first_ = initial_state;
  first_step_ = true;
}

Belief KittiLstmFilter::advance(const torch::Tensor& feature) {
  auto& heads = model_->heads;
  const int64_t batch = feature.size(0);
  torch::Tensor input = feature;
  if (dynamics_) {
    auto extra = torch::zeros({batch, 9}, feature.options());
    if (first_step_) {
      const auto theta = state_.narrow(1, 2, 1);
      const auto variances = torch::tensor(config_.kitti.baseline.initial_std, feature.options()).pow(2);
      extra = torch::cat({torch::cos(theta), torch::sin(theta), normalized_velocities(state_),
                          variances.unsqueeze(0).expand({batch, 5})}, 1);
    }
    input = torch::cat({feature, extra}, 1);
  }
  first_step_ = false;
  std::tie(hidden_, cell_) = heads->lstm_cell->forward(input, std::make_tuple(hidden_, cell_));
  const auto out = heads->decoder->forward(hidden_);
  if (dynamics_) {
    state_ = wrap_state(unicycle_.predict(state_) + out.narrow(1, 0, 5) / units_);
    const auto index = torch::tril_indices(5, 5, 0, torch::TensorOptions(torch::kLong).device(device_));
    auto lower = torch::zeros({batch, 5, 5}, out.options());
    lower.index_put_({torch::indexing::Slice(), index[0], index[1]}, out.narrow(1, 5, 15));
    lower = lower + torch::diag_embed(heads->covariance_bias).unsqueeze(0);
    const auto covariance_k = torch::matmul(lower, lower.transpose(1, 2)) + 1e-2 * torch::eye(5, out.options());
    const auto covariance = covariance_k / (units_.unsqueeze(1) * units_.unsqueeze(0));
    return {state_, covariance};
  }
  const auto& scale = config_.kitti.baseline.lstm_uni_position_scale;
  const auto dx = out.select(1, 0) * scale[0], dy = out.select(1, 1) * scale[1];
  const auto heading = torch::atan2(out.select(1, 2), out.select(1, 3));
  const auto t0 = first_.select(1, 2), c = torch::cos(t0), s = torch::sin(t0);
  const auto x = first_.select(1, 0) + c * dx - s * dy, y = first_.select(1, 1) + s * dx + c * dy;
  const auto theta = datasets::wrap_angle(t0 + heading);
  const double dt = unicycle_.dt();
  const auto previous = state_;
  const auto v = ((x - previous.select(1, 0)) * torch::cos(previous.select(1, 2)) +
                  (y - previous.select(1, 1)) * torch::sin(previous.select(1, 2))) / dt;
  const auto omega = datasets::wrap_angle(theta - previous.select(1, 2)) / dt;
  state_ = torch::stack({x, y, theta, v, omega}, 1);
  return {state_};
}

}  // namespace dnd::filters
