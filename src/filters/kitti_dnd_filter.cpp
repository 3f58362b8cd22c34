#include "src/filters/kitti_dnd_filter.h"

#include <torch/torch.h>

#include <vector>

#include "src/core/check.h"
#include "src/core/rng.h"

namespace dnd::filters {

KittiDndFilter::KittiDndFilter(models::KittiModel model, Config config, KittiVelocitySource source,
                         at::Generator generator)
    : model_(std::move(model)),
      config_(std::move(config)),
      source_(source),
      generator_(std::move(generator)),
      belief_generator_(generator_.clone()),
      device_(model_->parameters().front().device()),
      process_(config_.kitti.data.dt) {
  belief_generator_.set_current_seed(derive_seed(generator_.current_seed(), "belief"));
}

bool KittiDndFilter::has_belief() const {
  return source_ == KittiVelocitySource::kDiffusion && config_.diffusion.belief_samples > 0;
}

void KittiDndFilter::reset(const torch::Tensor& initial_state) {
  DND_CHECK(initial_state.dim() == 2 && initial_state.size(1) == 5,
            "KittiDndFilter::reset: initial state must be (B, 5) = [x, y, theta, v, omega], got ",
            initial_state.sizes());
  model_->eval();
  if (source_ == KittiVelocitySource::kDiffusion) {
    unet_ = std::make_unique<models::UnetInference>(model_->update->inference());
    if (config_.diffusion.unet_float16_columns) unet_->use_float16_columns();
  }
  state_ = initial_state.to(device_, torch::kFloat32);
}

torch::Tensor KittiDndFilter::velocities(const torch::Tensor& feature, const torch::Tensor& predicted) {
  if (source_ == KittiVelocitySource::kSensorHead) {
    return model_->denormalize_velocities(model_->sensor->velocities(feature));
  }
  const auto cond = model_->condition(feature, model_->normalize_state(predicted));
  return model_->denormalize_velocities(model_->update->estimate(*unet_, cond, generator_).select(1, 0));
}

torch::Tensor KittiDndFilter::advance(const torch::Tensor& feature, Belief* belief) {
  const auto predicted = process_.predict(state_);
  state_ = torch::cat({predicted.slice(1, 0, 3), velocities(feature, predicted)}, 1);
  if (belief && has_belief()) {  // N more samples of the same update, for the belief alone
    const int64_t n = config_.diffusion.belief_samples, batch = feature.size(0);
    const auto cond = model_->condition(feature, model_->normalize_state(predicted)).repeat_interleave(n, 0);
    const auto v = model_->denormalize_velocities(model_->update->sample(*unet_, cond, belief_generator_).select(1, 0));
    belief->particles = torch::cat({predicted.slice(1, 0, 3).unsqueeze(1).expand({batch, n, 3}), v.view({batch, n, 2})}, 2);
  }
  return state_;
}

Belief KittiDndFilter::step(const torch::Tensor& observation) {
  DND_CHECK(state_.defined(), "KittiDndFilter::step before reset");
  torch::NoGradGuard no_grad;
  DND_CHECK(observation.dim() == 4 && observation.size(0) == state_.size(0) && observation.size(1) == 6,
            "KittiDndFilter::step: observation must be (", state_.size(0), ", 6, H, W), got ",
            observation.sizes());
  Belief belief;
  belief.mean = advance(model_->encode(observation.to(device_, torch::kFloat32)), &belief);
  return belief;
}

KittiRollout KittiDndFilter::rollout(const torch::Tensor& observations, const torch::Tensor& initial_state,
                                     at::Generator& generator) {
  DND_CHECK(source_ == KittiVelocitySource::kDiffusion, "KittiDndFilter::rollout: the sensor alone does not train "
            "through time");
  DND_CHECK(observations.dim() == 5 && observations.size(1) == initial_state.size(0),
            "KittiDndFilter::rollout: observations must be (T, B, 6, H, W) for B = ", initial_state.size(0),
            " initial states, got ", observations.sizes());
  // The U-Net runs T x K times per call: as a differentiable snapshot (models/fast/unet_inference.h).
  const auto unet = model_->update->inference(/*differentiable=*/true);
  auto state = initial_state;
  std::vector<torch::Tensor> means, velocities;
  for (int64_t t = 0; t < observations.size(0); ++t) {
    const auto predicted = process_.predict(state);
    const auto feature = model_->encode(observations[t]);
    const auto cond = model_->condition(feature, model_->normalize_state(predicted));
    velocities.push_back(model_->update->sample(unet, cond, generator).select(1, 0));  // normalised (B, 2)
    state = torch::cat({predicted.slice(1, 0, 3), model_->denormalize_velocities(velocities.back())}, 1);
    means.push_back(state);
  }
  KittiRollout out;
  out.means = torch::stack(means, 0);
  out.normalized_velocities = torch::stack(velocities, 0);
  return out;
}

torch::Tensor KittiDndFilter::run(const torch::Tensor& observations, const torch::Tensor& initial_state) {
  DND_CHECK(observations.dim() == 5 && observations.size(2) == 6,
            "KittiDndFilter::run: observations must be (T, B, 6, H, W), got ", observations.sizes());
  reset(initial_state);
  torch::NoGradGuard no_grad;
  const int64_t length = observations.size(0), batch = observations.size(1);
  DND_CHECK(batch == state_.size(0), "KittiDndFilter::run: ", batch, " sequences but an initial state for ",
            state_.size(0));
  const auto features =
      model_->encode(observations.flatten(0, 1).to(device_, torch::kFloat32)).view({length, batch, -1});
  std::vector<torch::Tensor> states;
  for (int64_t t = 0; t < length; ++t) states.push_back(advance(features[t]));
  return torch::stack(states, 0);
}

}  // namespace dnd::filters
