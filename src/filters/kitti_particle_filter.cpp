#include "src/filters/kitti_particle_filter.h"

#include <torch/torch.h>

#include <cmath>

namespace dnd::filters {

KittiParticleFilter::KittiParticleFilter(models::KittiModel model, Config config, at::Generator generator)
    : KittiBaselineFilter(std::move(model), std::move(config), std::move(generator)) {}

void KittiParticleFilter::begin(const torch::Tensor& initial_state, bool training) {
  const auto& b = config_.kitti.baseline;
  const int64_t batch = initial_state.size(0), n = training ? b.samples_train : b.samples_test;
  const auto std = torch::tensor(b.initial_std, units_.options()) / units_;
  auto spread = torch::randn({batch, n, 5}, generator_).to(device_) * std;
  spread.narrow(2, 0, 3).zero_();  // the pose is known exactly
  set_ = {wrap_state(initial_state.unsqueeze(1) + spread),
          torch::full({batch, n}, -std::log(static_cast<double>(n)), units_.options())};
}

Belief KittiParticleFilter::advance(const torch::Tensor& feature) {
  set_ = soft_resample(set_, config_.kitti.baseline.resampling_alpha, generator_);
  const auto& old = set_.particles;
  const auto noise = torch::randn(old.sizes(), generator_).to(device_) * process_variances(old).sqrt();
  const auto particles = wrap_state(process(old) + noise);
  const auto log_w = set_.log_weights + model_->heads->log_likelihood(feature, normalized_velocities(particles));
  set_ = {particles, log_w - log_w.logsumexp(1, true)};
  const auto w = set_.log_weights.exp();
  const auto mean = circular_mean(particles, w);
  const auto covariance = make_valid_covariance(weighted_covariance(particles, mean, w), 1e-6);
  return {mean, covariance, set_.particles, set_.log_weights};
}

}  // namespace dnd::filters
