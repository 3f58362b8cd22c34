// The statistics of a table over seeds: a row's mean and standard errors, and the paired difference of two
// rows that a claimed ordering is judged by. Scores are per (seed, unit): a unit is a test trajectory
// (disk, its RMSE) or a test fold (KITTI, its m/m or deg/m); every row of a table is scored on the same
// units with the same seeds, so that two rows' scores pair up.
//   mean       over every seed and unit
//   seed SE    the sample std (n - 1) over seeds of the per-seed means / sqrt(seeds); 0 with one seed
//   unit SE    the sample std over units of the per-unit means over seeds / sqrt(units)
//   SE         sqrt(seed SE^2 + unit SE^2): the two independent sources of noise, what a new seed and what
//              another draw of test trajectories (folds) would change
// A claim "A < B" holds when mean(B - A) > 2 SE of the paired difference; "A <= B" when mean(A - B) <= 2 SE.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dnd::experiments {

// scores[s][u]: seed s, unit u; every seed has the same units.
using SeedScores = std::vector<std::vector<double>>;

struct SeedSummary {
  double mean = 0, seed_se = 0, unit_se = 0, se = 0;
  int64_t seeds = 0, units = 0;
};

// Throws when `scores` is empty or ragged.
SeedSummary summarize_seeds(const SeedScores& scores);

// The summary of a - b (same seeds, same units): the paired difference.
SeedSummary paired_difference(const SeedScores& a, const SeedScores& b);

// Whether a claim holds given the summary of better - worse.
bool claim_holds(const SeedSummary& better_minus_worse, bool strict);

// A line of table.md for a claim: "- DnD (10s) < DnD (5s) (RMSE, px): difference -0.123, SE 0.045 (seeds
// 0.030, trajectories 0.034; 3 seeds x 50 trajectories): holds".
std::string claim_line(const std::string& claim, const std::string& metric, const SeedSummary& difference,
                       const std::string& units, bool holds);

}  // namespace dnd::experiments
