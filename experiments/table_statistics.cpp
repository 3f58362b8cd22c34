#include "experiments/table_statistics.h"

#include <fmt/format.h>

#include <cmath>

#include "src/core/check.h"

namespace dnd::experiments {
namespace {

// Sample standard deviation / sqrt(n); 0 for fewer than two values.
double standard_error(const std::vector<double>& values) {
  const auto n = static_cast<double>(values.size());
  if (values.size() < 2) return 0;
  double mean = 0, var = 0;
  for (const double v : values) mean += v;
  mean /= n;
  for (const double v : values) var += (v - mean) * (v - mean);
  return std::sqrt(var / (n - 1) / n);
}

}  // namespace

SeedSummary summarize_seeds(const SeedScores& scores) {
  DND_CHECK(!scores.empty() && !scores.front().empty(), "summarize_seeds: no scores");
  const size_t units = scores.front().size();
  std::vector<double> seed_means, unit_means(units, 0.0);
  double total = 0;
  for (const auto& seed : scores) {
    DND_CHECK(seed.size() == units, "summarize_seeds: a seed has ", seed.size(), " scores, another ", units,
              " (every seed is scored on the same units)");
    double sum = 0;
    for (size_t u = 0; u < units; ++u) {
      sum += seed[u];
      unit_means[u] += seed[u] / static_cast<double>(scores.size());
    }
    seed_means.push_back(sum / static_cast<double>(units));
    total += sum;
  }
  SeedSummary s;
  s.seeds = static_cast<int64_t>(scores.size());
  s.units = static_cast<int64_t>(units);
  s.mean = total / static_cast<double>(units * scores.size());
  s.seed_se = standard_error(seed_means);
  s.unit_se = standard_error(unit_means);
  s.se = std::sqrt(s.seed_se * s.seed_se + s.unit_se * s.unit_se);
  return s;
}

SeedSummary paired_difference(const SeedScores& a, const SeedScores& b) {
  DND_CHECK(a.size() == b.size(), "paired_difference: ", a.size(), " seeds against ", b.size());
  SeedScores d(a.size());
  for (size_t s = 0; s < a.size(); ++s) {
    DND_CHECK(a[s].size() == b[s].size(), "paired_difference: seed ", s, " has ", a[s].size(), " units against ",
              b[s].size());
    for (size_t u = 0; u < a[s].size(); ++u) d[s].push_back(a[s][u] - b[s][u]);
  }
  return summarize_seeds(d);
}

bool claim_holds(const SeedSummary& d, bool strict) { return strict ? -d.mean > 2 * d.se : d.mean <= 2 * d.se; }

std::string claim_line(const std::string& claim, const std::string& metric, const SeedSummary& d,
                       const std::string& units, bool holds) {
  return fmt::format("- {} ({}): difference {:+.4f}, SE {:.4f} (seeds {:.4f}, {} {:.4f}; {} seed(s) x {} {}): {}\n",
                     claim, metric, d.mean, d.se, d.seed_se, units, d.unit_se, d.seeds, d.units, units,
                     holds ? "holds" : "does not hold");
}

}  // namespace dnd::experiments
