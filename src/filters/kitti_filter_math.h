// The shared mathematics of the KITTI baseline filters (Kloss et al. 2021, reference: docs/design.md §16):
// angle hygiene, the unicycle's Jacobian, sigma points, circular means, soft resampling and the training
// losses. State (x, y, theta, v, omega) in m, m, rad, m/s, rad/s; "K units" are m, m, deg, m/s, deg/s, the
// units in which Kloss et al. state their noise, covariances and losses (kitti_k_units converts).
#pragma once

#include <ATen/core/Generator.h>
#include <torch/types.h>

namespace dnd::filters {

// What a filter believed at every step of a window (a differentiable rollout): means (T, B, 5) and where the
// filter has them covariances (T, B, 5, 5), particles (T, B, N, 5) and their log weights (T, B, N); DnD also
// the update's samples of the normalised (v, omega) (T, B, 2), which its stage-3 loss compares.
struct KittiRollout {
  torch::Tensor means{}, covariances{}, particles{}, log_weights{}, normalized_velocities{};
};

// Per-dimension factor from the filter's units to K units: (1, 1, 180/pi, 1, 180/pi), (5,) in `options`.
torch::Tensor kitti_k_units(const torch::TensorOptions& options);

// theta and omega (columns 2 and 4 of the last axis) wrapped into [-pi, pi); the others unchanged. (..., 5).
torch::Tensor wrap_state(const torch::Tensor& state);

// a - b with theta and omega wrapped: (..., 5), e.g. a heading of 359 deg against 1 deg differs by -2 deg.
torch::Tensor state_difference(const torch::Tensor& a, const torch::Tensor& b);

// The Jacobian of Unicycle::predict at `state` (B, 5): (B, 5, 5), the identity but
// d x'/d theta = -v dt sin theta, d x'/d v = dt cos theta, d y'/d theta = v dt cos theta, d y'/d v = dt sin theta,
// d theta'/d omega = dt.
torch::Tensor unicycle_jacobian(const torch::Tensor& state, double dt);

// Symmetrised, non-finite matrices replaced by 1e6 I, plus `jitter` I: (..., D, D). Kloss' make_valid also
// lifts small singular values through an SVD; the jitter keeps every covariance positive definite without an
// eigendecomposition, whose gradient is undefined at the repeated eigenvalues of a diagonal covariance.
torch::Tensor make_valid_covariance(const torch::Tensor& covariance, double jitter);

// Weighted mean of points (B, N, 5) with weights (B, N) (summing to 1 per row): plain for x, y, v and
// circular (atan2 of the weighted sines and cosines) for theta and omega. -> (B, 5).
torch::Tensor circular_mean(const torch::Tensor& points, const torch::Tensor& weights);

// Weighted covariance sum_i w_i d_i d_i^T of the wrapped differences of points (B, N, 5) to `mean` (B, 5):
// (B, 5, 5); with `other` points (B, N, M) and their mean (B, M) the cross-covariance sum_i w_i d_i e_i^T.
torch::Tensor weighted_covariance(const torch::Tensor& points, const torch::Tensor& mean, const torch::Tensor& weights);
torch::Tensor weighted_cross_covariance(const torch::Tensor& points, const torch::Tensor& mean,
                                        const torch::Tensor& other, const torch::Tensor& other_mean,
                                        const torch::Tensor& weights);

// The unscented transform's points and weights for a Gaussian (mean (B, D), covariance (B, D, D)):
// points (B, 2D + 1, D) = mean, mean +- columns of L with L L^T = (D + lambda) P (Cholesky), lambda =
// alpha^2 (D + kappa) - D; weights of the mean W_m and of the covariance W_c, (2D + 1,) each. Any square
// root of (D + lambda) P gives the same mean and covariance; Kloss use the symmetric one.
struct SigmaPoints {
  torch::Tensor points, mean_weights, covariance_weights;
};
SigmaPoints unscented_points(const torch::Tensor& mean, const torch::Tensor& covariance, double alpha, double kappa,
                             double beta);

// N Monte Carlo points mean + L eps with eps ~ N(0, I) whitened (zero sample mean, identity sample
// covariance, as Kloss' ZCA whitening), so the points' sample mean and covariance are exactly mean and P;
// equal weights 1/N. points (B, N, D).
SigmaPoints monte_carlo_points(const torch::Tensor& mean, const torch::Tensor& covariance, int64_t count,
                               at::Generator& generator);

// Soft resampling (Karkus et al. 2018) of particles (B, N, D) with log weights (B, N): systematic sampling
// (one uniform offset per row) from q = (1 - alpha) w + alpha / N, new log weights log(w / q) of the drawn
// particles, normalised. The indices carry no gradient; the new weights do, through w.
struct ParticleSet {
  torch::Tensor particles, log_weights;
};
ParticleSet soft_resample(const ParticleSet& set, double alpha, at::Generator& generator);

// Kloss' filter losses per time step, in K units and float64, over a window: estimates (T, B, 5), covariances
// (T, B, 5, 5), truth (T, B, 5) -> (T, B).
//   squared_error  sum_k d_k^2 of d = wrapped (truth - estimate) in K units
//   gaussian_nll   (d^T P^-1 d + log det P + 5 log 2 pi) / 2 with P in K units (a non-finite or negative
//                  Mahalanobis term counts as 500)
torch::Tensor squared_error_k_units(const torch::Tensor& estimates, const torch::Tensor& truth);
torch::Tensor gaussian_nll_k_units(const torch::Tensor& estimates, const torch::Tensor& covariances,
                                   const torch::Tensor& truth);
// The mixture-likelihood loss of the particle filter: -log sum_i w_i N(truth; particle_i, sigma^2 I) in K units,
// each component's log density floored at -500; particles (T, B, N, 5), log weights (T, B, N) -> (T, B).
torch::Tensor mixture_nll_k_units(const torch::Tensor& particles, const torch::Tensor& log_weights,
                                  const torch::Tensor& truth, double sigma);

}  // namespace dnd::filters
