#include "src/filters/kitti_gaussian_filters.h"

#include <torch/torch.h>

#include <vector>

#include "datasets/kitti_dataset.h"
#include "src/core/check.h"

namespace dnd::filters {
namespace {

constexpr double kJitter = 1e-6;  // added to every covariance's diagonal (filter units^2)

// H = [e4; e5]: the observation is (v, omega).
torch::Tensor observation_matrix(const torch::TensorOptions& options) {
  auto h = torch::zeros({2, 5}, options);
  h[0][3] = 1;
  h[1][4] = 1;
  return h;
}

// (v, omega) differences with omega wrapped: (..., 2).
torch::Tensor velocity_difference(const torch::Tensor& a, const torch::Tensor& b) {
  const auto d = a - b;
  return torch::stack({d.select(-1, 0), datasets::wrap_angle(d.select(-1, 1))}, -1);
}

Gaussian joseph_posterior(const Gaussian& prior, const torch::Tensor& gain, const torch::Tensor& innovation,
                          const torch::Tensor& observation_noise) {
  const auto h = observation_matrix(prior.mean.options());
  const auto mean = wrap_state(prior.mean + torch::matmul(gain, innovation.unsqueeze(2)).squeeze(2));
  return {mean, make_valid_covariance(joseph_covariance(prior.covariance, gain, h, observation_noise), kJitter)};
}

}  // namespace

Gaussian ekf_predict(const Gaussian& belief, const StateMap& process, const torch::Tensor& jacobian,
                     const torch::Tensor& process_noise) {
  const auto p = torch::matmul(torch::matmul(jacobian, belief.covariance), jacobian.transpose(1, 2)) + process_noise;
  return {process(belief.mean), make_valid_covariance(p, kJitter)};
}

Gaussian sigma_point_predict(const SigmaPoints& sp, const StateMap& process, const torch::Tensor& process_noise) {
  const int64_t batch = sp.points.size(0), n = sp.points.size(1);
  const auto moved = process(wrap_state(sp.points).flatten(0, 1)).view({batch, n, 5});
  const auto mean = circular_mean(moved, sp.mean_weights);
  const auto p = weighted_covariance(moved, mean, sp.covariance_weights) + process_noise;
  return {mean, make_valid_covariance(p, kJitter)};
}

Gaussian ekf_update(const Gaussian& prior, const torch::Tensor& observation, const torch::Tensor& observation_noise) {
  const auto h = observation_matrix(prior.mean.options());
  const auto innovation = velocity_difference(observation, prior.mean.narrow(1, 3, 2));
  const auto pht = torch::matmul(prior.covariance, h.t());  // (B, 5, 2)
  const auto s = make_valid_covariance(torch::matmul(h, pht) + observation_noise, kJitter);
  return joseph_posterior(prior, kalman_gain(pht, s), innovation, observation_noise);
}

Gaussian sigma_point_update(const Gaussian& prior, const torch::Tensor& observation,
                            const torch::Tensor& observation_noise, const PointRule& points) {
  const auto sp = points(prior.mean, prior.covariance);
  const auto x = wrap_state(sp.points);              // (B, N, 5)
  const auto z = x.narrow(2, 3, 2);                  // (B, N, 2): H x
  const auto predicted = circular_mean(x, sp.mean_weights).narrow(1, 3, 2);  // v plain, omega circular
  const auto dz = velocity_difference(z, predicted.unsqueeze(1));
  const auto dx = state_difference(x, prior.mean.unsqueeze(1));
  const auto wc = sp.covariance_weights.unsqueeze(-1);
  const auto s = make_valid_covariance(torch::matmul((dz * wc).transpose(1, 2), dz) + observation_noise, kJitter);
  const auto pxz = torch::matmul((dx * wc).transpose(1, 2), dz);  // (B, 5, 2)
  return joseph_posterior(prior, kalman_gain(pxz, s), velocity_difference(observation, predicted), observation_noise);
}

KittiGaussianFilter::KittiGaussianFilter(models::KittiModel model, Config config, GaussianFilterKind kind,
                                         at::Generator generator)
    : KittiBaselineFilter(std::move(model), std::move(config), std::move(generator)), kind_(kind) {}

void KittiGaussianFilter::begin(const torch::Tensor& initial_state, bool training) {
  const auto& b = config_.kitti.baseline;
  belief_ = {initial_state, initial_covariance(initial_state.size(0))};
  if (kind_ == GaussianFilterKind::kUnscented) {
    points_ = [b](const torch::Tensor& mean, const torch::Tensor& covariance) {
      return unscented_points(mean, covariance, b.ukf_alpha, b.ukf_kappa, b.ukf_beta);
    };
  } else if (kind_ == GaussianFilterKind::kMonteCarlo) {
    const int64_t count = training ? b.samples_train : b.samples_test;
    points_ = [this, count](const torch::Tensor& mean, const torch::Tensor& covariance) {
      return monte_carlo_points(mean, covariance, count, generator_);
    };
  }
}

torch::Tensor KittiGaussianFilter::process_jacobian(const torch::Tensor& state) {
  torch::NoGradGuard no_grad;
  const auto s = state.detach();
  auto jacobian = unicycle_jacobian(s, unicycle_.dt());
  if (model_->heads->learned_process) {
    const double h = 1e-3;
    std::vector<torch::Tensor> columns;
    for (int64_t k = 0; k < 5; ++k) {
      auto up = s.clone(), down = s.clone();
      up.select(1, k).add_(h);
      down.select(1, k).sub_(h);
      columns.push_back(state_difference(process(up), process(down)) / (2 * h));
    }
    jacobian = torch::stack(columns, 2);  // (B, 5, 5): column k = d f / d x_k
  }
  return jacobian;
}

Belief KittiGaussianFilter::advance(const torch::Tensor& feature) {
  const StateMap f = [this](const torch::Tensor& x) { return process(x); };
  const auto [z, r_diag] = observation(feature);
  const auto r = torch::diag_embed(r_diag);
  if (kind_ == GaussianFilterKind::kExtended) {
    const auto q = torch::diag_embed(process_variances(belief_.mean));
    belief_ = ekf_update(ekf_predict(belief_, f, process_jacobian(belief_.mean), q), z, r);
  } else {
    // Q averaged over the points with the mean weights (heteroscedastic Q differs per point).
    const auto sp = points_(belief_.mean, belief_.covariance);
    const auto q_points = process_variances(wrap_state(sp.points));  // (B, N, 5)
    const auto q = torch::diag_embed((q_points * sp.mean_weights.unsqueeze(-1)).sum(1));
    belief_ = sigma_point_update(sigma_point_predict(sp, f, q), z, r, points_);
  }
  return {belief_.mean, belief_.covariance};
}

}  // namespace dnd::filters
