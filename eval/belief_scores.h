// Scores of a filter's stated uncertainty about the 2-D position: the Gaussian fitted to its belief (a
// Kalman filter's mean and covariance; of particles their weighted sample mean and covariance) against the
// truth, per time step.
//   NLL          -log N(truth; mean, P) = d^2/2 + log(2 pi) + log(det P)/2, d^2 the Mahalanobis distance
//                (truth - mean)^T P^-1 (truth - mean); P gets `jitter` I (units^2) added, so that a belief
//                of identical particles has a finite score
//   coverage     the fraction of steps whose truth lies in the central region of probability p, d^2 <=
//                -2 log(1 - p) in 2-D; for p = 0.1 .. 0.9 (the reliability curve) and for the 1-sigma (d <= 1,
//                ideal 1 - e^-1/2 = 39.3 %) and 2-sigma regions (d <= 2, ideal 1 - e^-2 = 86.5 %)
// A belief whose coverage is below p at every level is over-confident; above p, under-confident.
#pragma once

#include <torch/types.h>

#include <nlohmann/json_fwd.hpp>

#include <array>
#include <cstdint>
#include <string>
#include <utility>

#include "src/filters/filter.h"

namespace dnd::eval {

constexpr std::array<double, 9> kCoverageLevels{0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9};

struct BeliefScores {
  double nll_sum = 0;
  int64_t steps = 0;
  std::array<int64_t, kCoverageLevels.size()> inside{};  // steps inside the region of each level
  int64_t inside_1sigma = 0, inside_2sigma = 0;

  void add(const BeliefScores& other);
  double nll() const;  // mean over steps; NaN without steps
  double coverage(size_t level) const;
  double coverage_1sigma() const;
  double coverage_2sigma() const;
};

// The sums themselves as JSON (nll_sum, steps, inside, inside_1sigma, inside_2sigma), read back exactly;
// the reader throws naming `origin` and the field.
nlohmann::json belief_sums_json(const BeliefScores& scores);
BeliefScores belief_sums_from_json(const nlohmann::json& json, const std::string& origin);

// Adds the steps of means (N, 2), covariances (N, 2, 2) and the truth (N, 2) (float64 inside).
void score_gaussian_beliefs(const torch::Tensor& means, const torch::Tensor& covariances, const torch::Tensor& truth,
                            BeliefScores& out, double jitter = 1e-6);

// The Gaussian of particles (B, N, D) with log weights (B, N) (normalised; undefined: equal weights):
// the weighted mean (B, D) and the weighted covariance sum_i w_i (x_i - mean)(x_i - mean)^T (B, D, D); with
// equal weights the sample covariance (divided by N - 1).
std::pair<torch::Tensor, torch::Tensor> particle_gaussian(const torch::Tensor& particles,
                                                          const torch::Tensor& log_weights = {});

// The 2-D Gaussian of state columns [first, first + 2) of a filter's belief: its mean and covariance block
// where it has a covariance, else the Gaussian of its particles. Returns {mean (B, 2), covariance (B, 2, 2)};
// throws naming `filter_name` when the belief has neither.
std::pair<torch::Tensor, torch::Tensor> belief_gaussian(const filters::Belief& belief, int64_t first,
                                                        const std::string& filter_name);

}  // namespace dnd::eval
