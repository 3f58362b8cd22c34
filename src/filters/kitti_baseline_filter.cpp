#include "src/filters/kitti_baseline_filter.h"

#include <torch/torch.h>

#include <vector>

#include "src/core/check.h"
#include "src/filters/kitti_filter_math.h"

namespace dnd::filters {

KittiBaselineFilter::KittiBaselineFilter(models::KittiModel model, Config config, at::Generator generator)
    : model_(std::move(model)),
      config_(std::move(config)),
      generator_(std::move(generator)),
      device_(model_->parameters().front().device()),
      unicycle_(config_.kitti.data.dt),
      units_(kitti_k_units(torch::TensorOptions(torch::kFloat32).device(device_))) {
  DND_CHECK(model_->heads, "KITTI filter ", config_.kitti.method,
            ": the model has no baseline parts (it is a DnD model; build it with make_kitti_model)");
}

void KittiBaselineFilter::reset(const torch::Tensor& initial_state) {
  DND_CHECK(initial_state.dim() == 2 && initial_state.size(1) == 5, "KITTI filter ", name(),
            ": the initial state must be (B, 5) = [x, y, theta, v, omega], got ", initial_state.sizes());
  model_->eval();
  torch::NoGradGuard no_grad;
  begin(initial_state.to(device_, torch::kFloat32), false);
  stepping_ = true;
}

Belief KittiBaselineFilter::step(const torch::Tensor& observation) {
  DND_CHECK(stepping_, "KITTI filter ", name(), ": step before reset");
  DND_CHECK(observation.dim() == 4 && observation.size(1) == 6, "KITTI filter ", name(),
            ": an observation must be (B, 6, H, W), got ", observation.sizes());
  torch::NoGradGuard no_grad;
  return advance(model_->encode(observation.to(device_, torch::kFloat32)));
}

torch::Tensor KittiBaselineFilter::run(const torch::Tensor& observations, const torch::Tensor& initial_state) {
  DND_CHECK(observations.dim() == 5 && observations.size(2) == 6, "KITTI filter ", name(),
            ": observations must be (T, B, 6, H, W), got ", observations.sizes());
  DND_CHECK(initial_state.dim() == 2 && initial_state.size(0) == observations.size(1) && initial_state.size(1) == 5,
            "KITTI filter ", name(), ": ", observations.size(1), " sequences need an initial state (",
            observations.size(1), ", 5), got ", initial_state.sizes());
  model_->eval();
  torch::NoGradGuard no_grad;
  const int64_t length = observations.size(0), batch = observations.size(1);
  const auto features =
      model_->encode(observations.flatten(0, 1).to(device_, torch::kFloat32)).view({length, batch, -1});
  const auto out = rollout(features, initial_state.to(device_, torch::kFloat32), false);
  stepping_ = false;
  return out.means;
}

KittiRollout KittiBaselineFilter::rollout(const torch::Tensor& features, const torch::Tensor& initial_state,
                                         bool training) {
  begin(initial_state, training);
  std::vector<torch::Tensor> means, covariances, particles, log_weights;
  for (int64_t t = 0; t < features.size(0); ++t) {
    const auto b = advance(features[t]);
    means.push_back(b.mean);
    if (b.covariance.defined()) covariances.push_back(b.covariance);
    if (b.particles.defined()) particles.push_back(b.particles);
    if (b.log_weights.defined()) log_weights.push_back(b.log_weights);
  }
  const auto stack = [](const std::vector<torch::Tensor>& v) { return v.empty() ? torch::Tensor() : torch::stack(v); };
  return {stack(means), stack(covariances), stack(particles), stack(log_weights)};
}

torch::Tensor KittiBaselineFilter::normalized_velocities(const torch::Tensor& state) {
  return model_->normalize_velocities(state.narrow(-1, 3, 2));
}

torch::Tensor KittiBaselineFilter::process(const torch::Tensor& state) {
  const auto flat = state.reshape({-1, 5});
  auto next = unicycle_.predict(flat);
  auto& heads = model_->heads;
  if (heads && heads->learned_process) {
    const auto inputs = torch::cat({normalized_velocities(flat), torch::cos(flat.narrow(1, 2, 1)),
                                    torch::sin(flat.narrow(1, 2, 1))}, 1);
    next = next + heads->process_correction(inputs) / units_;
  }
  return wrap_state(next).view(state.sizes());
}

torch::Tensor KittiBaselineFilter::process_variances(const torch::Tensor& state) {
  const auto flat = state.reshape({-1, 5});
  return (model_->heads->process_variances(normalized_velocities(flat)) / units_.pow(2)).view(state.sizes());
}

std::pair<torch::Tensor, torch::Tensor> KittiBaselineFilter::observation(const torch::Tensor& feature) {
  const auto z = model_->denormalize_velocities(model_->sensor->velocities(feature));
  const auto r = model_->heads->observation_variances(feature) / units_.narrow(0, 3, 2).pow(2);
  return {z, r};
}

torch::Tensor KittiBaselineFilter::initial_covariance(int64_t batch) {
  const auto std = torch::tensor(config_.kitti.baseline.initial_std, units_.options()) / units_;
  return torch::diag_embed(std.pow(2)).unsqueeze(0).expand({batch, 5, 5}).contiguous();
}

}  // namespace dnd::filters
