// `dnd table PRESET`: every row of the paper's disk table (Table II) from one command.
// A table preset (experiments/table_preset.h) lists training runs and rows.
// Each run trains as experiments/table_runs.h says (its grid searched on val, then once per seed; its own
// process with parallel > 1); a finished job is skipped, an interrupted one resumes. Then every row's final
// checkpoint of every seed is evaluated on val and once on the test split (the same evaluation seed for
// every row) into <run_dir>/rows/<row>[/seed_S]/, and the table is written to <run_dir>/table.{md,json,csv}:
// per row the RMSE (mean over seeds and test trajectories), the paper's "±", its standard errors
// (experiments/table_statistics.h), visible / occluded RMSE, the val RMSE, the belief's NLL and 1-/2-sigma
// coverage on visible and occluded frames (eval/belief_scores.h; "" for a row without a belief),
// parameters, training time and the paper's number. table.md goes on with the claimed orderings (each
// paired difference with its SE and whether it holds), the learned rows worse than the sensor alone on val
// (a bug to find), and every grid's val scores and choice. Plots (eval/plots.h, CSV and gnuplot script
// beside each PNG): table_bars.png (RMSE beside the paper's), reliability.png (observed against expected
// coverage of every row with a belief), trajectories/trajectory_NNN.png (the first test trajectories with
// every row overlaid, first seed) and every job's training.png. The process model and the occlusion
// reference close the table. No choice looks at the test split.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "eval/belief_scores.h"
#include "experiments/table_runs.h"
#include "experiments/table_statistics.h"

namespace dnd::experiments {

struct DiskTableRow {
  std::string name, paper, filter;  // filter: the row's `filter:` ("" = its run's method's)
  std::string kind = "filter";  // "filter", or "reference" (the sensor alone, dead reckoning, the truth)
  // Test split, pixels, over every seed: the mean RMSE, the paper's "±", the standard errors; visible /
  // occluded frames' RMSE (mean over seeds).
  double rmse = 0, spread = 0, se = 0, seed_se = 0, trajectory_se = 0, rmse_visible = 0, rmse_occluded = 0;
  double val_rmse = std::nan("");  // the same on the val split; NaN where the data has none
  SeedScores test_scores, val_scores;  // per seed, per trajectory RMSE
  bool has_belief = false;
  eval::BeliefScores belief_visible, belief_occluded;  // summed over seeds (test split)
  int64_t parameters = 0;
  double train_seconds = -1;  // the row's chain, every grid point and seed; -1: unknown
  std::string warning;        // why the row is suspect (worse than the sensor alone on val); "" = none
};

// Trains what the selected rows need, evaluates them and writes the table; returns its rows.
std::vector<DiskTableRow> run_disk_table(const TablePreset& preset, const TableOptions& options);

// A grid point's validation score for the table: its val RMSE (pixels) over table.eval_trajectories.
// Evaluates `row` on its final job of `seed` on val (where the data has it: the split every choice was made
// on, for reference) and on test (with table.belief_samples), and records both (table_runs.h); `fold` is -1.
void evaluate_disk_table_row(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold);

double disk_table_val_score(const TablePreset& preset, const Config& config, const std::string& checkpoint,
                            const std::string& out_dir);

// The claims of the preset as lines of table.md: each paired difference (per seed and test trajectory)
// with its SE and whether the ordering holds (experiments/table_statistics.h).
std::string disk_claim_lines(const TablePreset& preset, const std::vector<DiskTableRow>& rows);

std::string disk_table_markdown(const TablePreset& preset, const std::vector<DiskTableRow>& rows);

}  // namespace dnd::experiments
