#include "src/filters/kalman.h"

#include <torch/torch.h>

#include "src/core/check.h"

namespace dnd::filters {
namespace {

torch::Tensor batched(const torch::Tensor& m, int64_t batch) {
  return m.dim() == 2 ? m.unsqueeze(0).expand({batch, m.size(0), m.size(1)}) : m;
}

}  // namespace

Gaussian kalman_predict(const Gaussian& belief, const torch::Tensor& transition, const torch::Tensor& process_noise) {
  const int64_t batch = belief.mean.size(0), d = belief.mean.size(1);
  DND_CHECK(transition.sizes() == torch::IntArrayRef({d, d}), "kalman_predict: transition must be (", d, ", ", d,
            "), got ", transition.sizes());
  const auto a = transition.to(belief.mean.options());
  return {torch::matmul(belief.mean, a.t()),
          torch::matmul(torch::matmul(a, belief.covariance), a.t()) + batched(process_noise, batch)};
}

KalmanUpdate kalman_update(const Gaussian& prior, const torch::Tensor& observation,
                           const torch::Tensor& observation_noise, const torch::Tensor& observation_matrix,
                           double jitter) {
  const int64_t batch = prior.mean.size(0), d = prior.mean.size(1), m = observation.size(1);
  DND_CHECK(observation_matrix.sizes() == torch::IntArrayRef({m, d}), "kalman_update: H must be (", m, ", ", d,
            "), got ", observation_matrix.sizes());
  const auto h = observation_matrix.to(prior.mean.options());
  const auto r = batched(observation_noise, batch);
  const auto p = prior.covariance;
  const auto pht = torch::matmul(p, h.t());  // (B, D, M)
  const auto s = torch::matmul(h, pht) + r + jitter * torch::eye(m, prior.mean.options());
  const auto gain = kalman_gain(pht, s);  // (B, D, M)
  const auto innovation = observation - torch::matmul(prior.mean, h.t());
  const auto mean = prior.mean + torch::matmul(gain, innovation.unsqueeze(2)).squeeze(2);
  return {Gaussian{mean, joseph_covariance(p, gain, h, r)}, gain};
}

torch::Tensor kalman_gain(const torch::Tensor& pht, const torch::Tensor& innovation_covariance) {
  // K = P H^T S^-1, through S^T K^T = H P^T (S symmetric): one solve.
  return torch::linalg::solve(innovation_covariance, pht.transpose(1, 2), /*left=*/true).transpose(1, 2);
}

torch::Tensor joseph_covariance(const torch::Tensor& covariance, const torch::Tensor& gain,
                                const torch::Tensor& observation_matrix, const torch::Tensor& observation_noise) {
  const auto i_kh = torch::eye(covariance.size(-1), covariance.options()) - torch::matmul(gain, observation_matrix);
  return torch::matmul(torch::matmul(i_kh, covariance), i_kh.transpose(1, 2)) +
         torch::matmul(torch::matmul(gain, observation_noise), gain.transpose(1, 2));
}

torch::Tensor cholesky_covariance(const torch::Tensor& raw) {
  DND_CHECK(raw.dim() == 2 && raw.size(1) == 3, "cholesky_covariance: raw must be (B, 3), got ", raw.sizes());
  const auto zero = torch::zeros_like(raw.select(1, 0));
  const auto l = torch::stack({torch::stack({raw.select(1, 0).exp(), zero}, 1),
                               torch::stack({raw.select(1, 1), raw.select(1, 2).exp()}, 1)},
                              1);  // (B, 2, 2)
  return torch::matmul(l, l.transpose(1, 2));
}

}  // namespace dnd::filters
