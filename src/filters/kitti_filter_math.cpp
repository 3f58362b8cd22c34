#include "src/filters/kitti_filter_math.h"

#include <torch/torch.h>

#include <cmath>

#include "datasets/kitti_dataset.h"
#include "src/core/check.h"
#include "src/core/constants.h"

namespace dnd::filters {
namespace {

void check_state(const torch::Tensor& state, const char* where) {
  DND_CHECK(state.dim() >= 1 && state.size(-1) == 5, where, ": the last axis must be the 5-d state "
            "(x, y, theta, v, omega), got ", state.sizes());
}

// Columns 2 and 4 of the last axis mapped by `angle`, the others kept.
template <class F>
torch::Tensor map_angles(const torch::Tensor& state, F angle) {
  return torch::stack({state.select(-1, 0), state.select(-1, 1), angle(state.select(-1, 2)), state.select(-1, 3),
                       angle(state.select(-1, 4))},
                      -1);
}

}  // namespace

torch::Tensor kitti_k_units(const torch::TensorOptions& options) {
  return torch::tensor({1.0, 1.0, kDegreesPerRadian, 1.0, kDegreesPerRadian}, options);
}

torch::Tensor wrap_state(const torch::Tensor& state) {
  check_state(state, "wrap_state");
  return map_angles(state, [](const torch::Tensor& a) { return datasets::wrap_angle(a); });
}

torch::Tensor state_difference(const torch::Tensor& a, const torch::Tensor& b) { return wrap_state(a - b); }

torch::Tensor unicycle_jacobian(const torch::Tensor& state, double dt) {
  DND_CHECK(state.dim() == 2 && state.size(1) == 5, "unicycle_jacobian: state must be (B, 5), got ", state.sizes());
  const int64_t batch = state.size(0);
  const auto theta = state.select(1, 2), v = state.select(1, 3);
  auto f = torch::eye(5, state.options()).unsqueeze(0).repeat({batch, 1, 1});
  f.select(1, 0).select(1, 2).copy_(-v * dt * torch::sin(theta));
  f.select(1, 0).select(1, 3).copy_(dt * torch::cos(theta));
  f.select(1, 1).select(1, 2).copy_(v * dt * torch::cos(theta));
  f.select(1, 1).select(1, 3).copy_(dt * torch::sin(theta));
  f.select(1, 2).select(1, 4).fill_(dt);
  return f;
}

torch::Tensor make_valid_covariance(const torch::Tensor& covariance, double jitter) {
  const int64_t d = covariance.size(-1);
  const auto eye = torch::eye(d, covariance.options());
  const auto finite = torch::isfinite(covariance).flatten(-2).all(-1).unsqueeze(-1).unsqueeze(-1);
  const auto valid = torch::where(finite, covariance, 1e6 * eye);
  return 0.5 * (valid + valid.transpose(-1, -2)) + jitter * eye;
}

torch::Tensor circular_mean(const torch::Tensor& points, const torch::Tensor& weights) {
  check_state(points, "circular_mean");
  const auto w = weights.unsqueeze(-1);
  const auto linear = (points * w).sum(-2);
  const auto angle = [&](int64_t k) {
    const auto a = points.select(-1, k);
    return torch::atan2((torch::sin(a) * weights).sum(-1), (torch::cos(a) * weights).sum(-1));
  };
  return torch::stack({linear.select(-1, 0), linear.select(-1, 1), angle(2), linear.select(-1, 3), angle(4)}, -1);
}

torch::Tensor weighted_cross_covariance(const torch::Tensor& points, const torch::Tensor& mean,
                                        const torch::Tensor& other, const torch::Tensor& other_mean,
                                        const torch::Tensor& weights) {
  const auto d = state_difference(points, mean.unsqueeze(-2));  // (B, N, 5)
  const auto e = other.size(-1) == 5 ? state_difference(other, other_mean.unsqueeze(-2))
                                     : other - other_mean.unsqueeze(-2);
  return torch::matmul((d * weights.unsqueeze(-1)).transpose(-1, -2), e);
}

torch::Tensor weighted_covariance(const torch::Tensor& points, const torch::Tensor& mean, const torch::Tensor& weights) {
  return weighted_cross_covariance(points, mean, points, mean, weights);
}

SigmaPoints unscented_points(const torch::Tensor& mean, const torch::Tensor& covariance, double alpha, double kappa,
                             double beta) {
  DND_CHECK(mean.dim() == 2 && covariance.dim() == 3 && covariance.size(1) == mean.size(1) &&
                covariance.size(2) == mean.size(1),
            "unscented_points: mean (B, D) and covariance (B, D, D), got ", mean.sizes(), " and ", covariance.sizes());
  const int64_t d = mean.size(1);
  const double lambda = alpha * alpha * (static_cast<double>(d) + kappa) - static_cast<double>(d);
  const auto root = torch::linalg::cholesky((static_cast<double>(d) + lambda) * covariance);  // (B, D, D)
  const auto columns = root.transpose(1, 2);                                                    // row i = column i
  const auto centre = mean.unsqueeze(1);
  const auto points = torch::cat({centre, centre + columns, centre - columns}, 1);
  auto wm = torch::full({2 * d + 1}, 1.0 / (2.0 * (static_cast<double>(d) + lambda)), mean.options());
  auto wc = wm.clone();
  wm[0] = lambda / (static_cast<double>(d) + lambda);
  wc[0] = lambda / (static_cast<double>(d) + lambda) + (1.0 - alpha * alpha + beta);
  return {points, wm, wc};
}

SigmaPoints monte_carlo_points(const torch::Tensor& mean, const torch::Tensor& covariance, int64_t count,
                               at::Generator& generator) {
  const int64_t batch = mean.size(0), d = mean.size(1);
  DND_CHECK(count > d, "monte_carlo_points: ", count, " points cannot have a full-rank covariance in ", d, " dimensions");
  torch::Tensor eps;
  {
    torch::NoGradGuard no_grad;
    auto e = torch::randn({batch, count, d}, generator, torch::TensorOptions(torch::kFloat64)).to(mean.device());
    e = e - e.mean(1, true);
    const auto c = torch::matmul(e.transpose(1, 2), e) / static_cast<double>(count);
    const auto [values, vectors] = torch::linalg::eigh(c, "L");
    const auto inverse_root =
        torch::matmul(vectors * values.clamp_min(1e-12).rsqrt().unsqueeze(1), vectors.transpose(1, 2));
    eps = torch::matmul(e, inverse_root).to(mean.dtype());
  }
  const auto root = torch::linalg::cholesky(covariance);
  const auto points = mean.unsqueeze(1) + torch::matmul(eps, root.transpose(1, 2));
  const auto w = torch::full({count}, 1.0 / static_cast<double>(count), mean.options());
  return {points, w, w};
}

ParticleSet soft_resample(const ParticleSet& set, double alpha, at::Generator& generator) {
  const int64_t batch = set.particles.size(0), n = set.particles.size(1);
  const auto w = set.log_weights.exp();
  const auto q = (1.0 - alpha) * w + alpha / static_cast<double>(n);
  torch::Tensor indices;
  {
    torch::NoGradGuard no_grad;
    const auto cumulative = q.detach().cumsum(1);
    const auto offset = torch::rand({batch, 1}, generator, torch::TensorOptions(torch::kFloat64)).to(q.device());
    const auto positions =
        ((torch::arange(n, q.options()).unsqueeze(0) + offset.to(q.dtype())) / static_cast<double>(n));
    indices = torch::searchsorted(cumulative / cumulative.select(1, n - 1).unsqueeze(1), positions)
                  .clamp_max(n - 1);
  }
  const auto particles = set.particles.gather(1, indices.unsqueeze(-1).expand({batch, n, set.particles.size(2)}));
  const auto log_w = set.log_weights.gather(1, indices) - q.gather(1, indices).log();
  return {particles, log_w - log_w.logsumexp(1, true)};
}

torch::Tensor squared_error_k_units(const torch::Tensor& estimates, const torch::Tensor& truth) {
  const auto d = state_difference(truth.to(torch::kFloat64), estimates.to(torch::kFloat64)) *
                 kitti_k_units(torch::TensorOptions(torch::kFloat64).device(truth.device()));
  return d.pow(2).sum(-1);
}

torch::Tensor gaussian_nll_k_units(const torch::Tensor& estimates, const torch::Tensor& covariances,
                                   const torch::Tensor& truth) {
  const auto options = torch::TensorOptions(torch::kFloat64).device(truth.device());
  const auto u = kitti_k_units(options);
  const auto d = (state_difference(truth.to(torch::kFloat64), estimates.to(torch::kFloat64)) * u).unsqueeze(-1);
  const auto p = make_valid_covariance(covariances.to(torch::kFloat64) * u.unsqueeze(-1) * u, 1e-9);
  const auto root = torch::linalg::cholesky(p);
  const auto whitened = torch::linalg::solve_triangular(root, d, /*upper=*/false, /*left=*/true, false);
  auto mahalanobis = whitened.pow(2).sum({-2, -1});
  mahalanobis = torch::where(torch::isfinite(mahalanobis) & (mahalanobis >= 0), mahalanobis,
                             torch::full_like(mahalanobis, 500.0));
  const auto log_det = 2.0 * root.diagonal(0, -2, -1).log().sum(-1);
  return 0.5 * (mahalanobis + log_det + 5.0 * std::log(2.0 * kPi));
}

torch::Tensor mixture_nll_k_units(const torch::Tensor& particles, const torch::Tensor& log_weights,
                                  const torch::Tensor& truth, double sigma) {
  const auto options = torch::TensorOptions(torch::kFloat64).device(truth.device());
  const auto d = state_difference(truth.to(torch::kFloat64).unsqueeze(-2), particles.to(torch::kFloat64)) *
                 kitti_k_units(options);  // (T, B, N, 5)
  const auto component =
      (-0.5 * d.pow(2).sum(-1) / (sigma * sigma) - 5.0 * std::log(sigma) - 2.5 * std::log(2.0 * kPi))
          .clamp_min(-500.0);
  return -(log_weights.to(torch::kFloat64) + component).logsumexp(-1);
}

}  // namespace dnd::filters
