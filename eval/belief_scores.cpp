#include "eval/belief_scores.h"

#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <cmath>
#include <limits>

#include "src/core/check.h"

namespace dnd::eval {

nlohmann::json belief_sums_json(const BeliefScores& b) {
  return {{"nll_sum", b.nll_sum}, {"steps", b.steps}, {"inside", b.inside}, {"inside_1sigma", b.inside_1sigma},
          {"inside_2sigma", b.inside_2sigma}};
}

BeliefScores belief_sums_from_json(const nlohmann::json& j, const std::string& origin) {
  BeliefScores b;
  try {
    b.nll_sum = j.at("nll_sum").get<double>();
    b.steps = j.at("steps").get<int64_t>();
    const auto inside = j.at("inside").get<std::vector<int64_t>>();
    DND_CHECK(inside.size() == b.inside.size(), origin, ": a belief's 'inside' has ", inside.size(),
              " levels, not ", b.inside.size());
    std::copy(inside.begin(), inside.end(), b.inside.begin());
    b.inside_1sigma = j.at("inside_1sigma").get<int64_t>();
    b.inside_2sigma = j.at("inside_2sigma").get<int64_t>();
  } catch (const nlohmann::json::exception& e) {
    throw Error(str_cat(origin, ": malformed belief scores (", e.what(), ")"));
  }
  return b;
}

void BeliefScores::add(const BeliefScores& other) {
  nll_sum += other.nll_sum;
  steps += other.steps;
  for (size_t i = 0; i < inside.size(); ++i) inside[i] += other.inside[i];
  inside_1sigma += other.inside_1sigma;
  inside_2sigma += other.inside_2sigma;
}

double BeliefScores::nll() const {
  return steps ? nll_sum / static_cast<double>(steps) : std::numeric_limits<double>::quiet_NaN();
}
double BeliefScores::coverage(size_t level) const {
  return steps ? static_cast<double>(inside.at(level)) / static_cast<double>(steps)
               : std::numeric_limits<double>::quiet_NaN();
}
double BeliefScores::coverage_1sigma() const {
  return steps ? static_cast<double>(inside_1sigma) / static_cast<double>(steps) : std::numeric_limits<double>::quiet_NaN();
}
double BeliefScores::coverage_2sigma() const {
  return steps ? static_cast<double>(inside_2sigma) / static_cast<double>(steps) : std::numeric_limits<double>::quiet_NaN();
}

void score_gaussian_beliefs(const torch::Tensor& means, const torch::Tensor& covariances, const torch::Tensor& truth,
                            BeliefScores& out, double jitter) {
  DND_CHECK(means.dim() == 2 && means.size(1) == 2 && truth.sizes() == means.sizes() &&
                covariances.dim() == 3 && covariances.size(0) == means.size(0) && covariances.size(1) == 2 &&
                covariances.size(2) == 2,
            "score_gaussian_beliefs: means and truth must be (N, 2) and covariances (N, 2, 2), got ", means.sizes(),
            ", ", truth.sizes(), " and ", covariances.sizes());
  if (means.size(0) == 0) return;
  const auto opts = torch::TensorOptions().dtype(torch::kFloat64);
  const auto p = covariances.to(torch::kCPU, torch::kFloat64) + jitter * torch::eye(2, opts);
  const auto e = (truth.to(torch::kCPU, torch::kFloat64) - means.to(torch::kCPU, torch::kFloat64)).contiguous();
  const auto pa = p.contiguous();
  const auto* pp = pa.data_ptr<double>();
  const auto* ep = e.data_ptr<double>();
  for (int64_t i = 0; i < means.size(0); ++i) {
    const double a = pp[4 * i], b = pp[4 * i + 1], c = pp[4 * i + 2], d = pp[4 * i + 3];
    const double det = a * d - b * c;
    const double ex = ep[2 * i], ey = ep[2 * i + 1];
    // d^2 = e^T P^-1 e with P^-1 = [d -b; -c a] / det.
    const double d2 = (ex * (d * ex - b * ey) + ey * (-c * ex + a * ey)) / det;
    DND_CHECK(det > 0 && std::isfinite(d2), "score_gaussian_beliefs: step ", i, " has a covariance that is not "
              "positive definite (det ", det, ")");
    out.nll_sum += 0.5 * d2 + std::log(2 * M_PI) + 0.5 * std::log(det);
    for (size_t l = 0; l < kCoverageLevels.size(); ++l) out.inside[l] += d2 <= -2 * std::log(1 - kCoverageLevels[l]);
    out.inside_1sigma += d2 <= 1;
    out.inside_2sigma += d2 <= 4;
    ++out.steps;
  }
}

std::pair<torch::Tensor, torch::Tensor> particle_gaussian(const torch::Tensor& particles,
                                                          const torch::Tensor& log_weights) {
  DND_CHECK(particles.dim() == 3 && particles.size(1) >= 2, "particle_gaussian: particles must be (B, N >= 2, D), got ",
            particles.sizes());
  const int64_t n = particles.size(1);
  const auto x = particles.to(torch::kFloat64);
  torch::Tensor w;
  double correction = 1;
  if (log_weights.defined()) {
    DND_CHECK(log_weights.dim() == 2 && log_weights.size(0) == particles.size(0) && log_weights.size(1) == n,
              "particle_gaussian: log weights must be (B, N) = (", particles.size(0), ", ", n, "), got ",
              log_weights.sizes());
    w = log_weights.to(torch::kFloat64).exp();
  } else {
    w = torch::full({particles.size(0), n}, 1.0 / static_cast<double>(n), x.options());
    correction = static_cast<double>(n) / static_cast<double>(n - 1);
  }
  const auto mean = (w.unsqueeze(2) * x).sum(1);
  const auto d = x - mean.unsqueeze(1);
  const auto cov = torch::matmul((d * w.unsqueeze(2)).transpose(1, 2), d) * correction;
  return {mean, cov};
}

std::pair<torch::Tensor, torch::Tensor> belief_gaussian(const filters::Belief& belief, int64_t first,
                                                        const std::string& filter_name) {
  if (belief.covariance.defined()) {
    return {belief.mean.slice(1, first, first + 2), belief.covariance.slice(1, first, first + 2).slice(2, first, first + 2)};
  }
  DND_CHECK(belief.particles.defined(), "filter '", filter_name, "' states a belief but its step returned neither a "
            "covariance nor particles");
  return particle_gaussian(belief.particles.slice(2, first, first + 2), belief.log_weights);
}

}  // namespace dnd::eval
