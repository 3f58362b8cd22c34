// `dnd table configs/kitti/table_*.yaml`: every row of the paper's KITTI table (Table III) from one command.
// Every run of the preset (experiments/table_preset.h) trains per fold as experiments/table_runs.h says
// (resumable, --parallel, one process per job; a grid is chosen per fold on that fold's own validation
// sequences, which are never its test sequence; then once per seed). Then every row's final checkpoint of
// every seed and fold is evaluated with its filter on the fold's held-out sequence (test, once) and on its
// validation sequences (val) into <run_dir>/rows/<row>[/seed_S]/fold_K/{test,val}, and the table is written
// to <run_dir>/table.{md,json,csv}: per row the m/m and deg/m mean over seeds and folds with the standard
// error over folds (population std / sqrt(folds) of the per-fold means over seeds) and over seeds, the val
// means, per-fold values (table.json), the paper's numbers, parameters and the filter's steps/s at batch 1;
// dead reckoning closes the table; the claimed orderings follow, each metric's paired difference per seed
// and fold (experiments/table_statistics.h), and every grid's choices. Plots: table_bars.png (m/m and deg/m per row with 2-SE error bars
// beside the paper's) and every run's training curves.
#pragma once

#include <string>
#include <vector>

#include "eval/belief_scores.h"
#include "experiments/table_runs.h"
#include "experiments/table_statistics.h"

namespace dnd::experiments {

struct KittiTableRow {
  std::string name, paper, paper_deg;
  std::string filter;   // the row's `filter:` ("" = its run's method's)
  std::string warning;  // why the row is suspect (worse than the sensor alone on val m/m); "" = none
  std::string kind = "filter";  // "filter", "smoother" (sees the whole window) or "reference" (the sensor alone,
                                // dead reckoning)
  std::vector<double> m_per_m, deg_per_m;          // test, per fold (in preset.folds order), mean over seeds
  std::vector<double> val_m_per_m, val_deg_per_m;  // val, per fold, mean over seeds
  SeedScores test_m_scores, test_deg_scores;       // test, per seed, per fold
  double mean_m_per_m = 0, se_m_per_m = 0, mean_deg_per_m = 0, se_deg_per_m = 0;
  double seed_se_m_per_m = 0, seed_se_deg_per_m = 0;  // over seeds (experiments/table_statistics.h)
  double val_mean_m_per_m = 0, val_mean_deg_per_m = 0;
  int64_t parameters = 0;
  bool has_belief = false;        // the row's filter states a belief (eval/belief_scores.h)
  eval::BeliefScores belief;      // of (v, omega) on the test folds, every seed and step
  double steps_per_second = 0;  // batch 1, one thread, fold 0's checkpoint; 0 = not measured
  double train_seconds = -1;    // summed over folds and the row's chain of runs; -1 = unknown
};

// Trains what the selected rows need on every fold, evaluates them and writes the table; returns its rows.
std::vector<KittiTableRow> run_kitti_table(const TablePreset& preset, const TableOptions& options);

// A grid point's validation score for the table: its m/m on its fold's validation sequences, with its
// method's filter (a stage-0 run: the sensor alone).
// Evaluates `row` on its final job of `seed` on `fold`'s validation sequences (where the data has them) and
// its test sequence (with table.belief_samples), and records {val, test} fold results (table_runs.h); the
// first fold of the first seed also records the model's parameter count, its filter's steps per second and
// whether it smooths.
void evaluate_kitti_table_row(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold);

double kitti_table_val_score(const TablePreset& preset, const Config& config, const std::string& checkpoint,
                             const std::string& out_dir);

std::string kitti_table_markdown(const TablePreset& preset, const std::vector<KittiTableRow>& rows);

}  // namespace dnd::experiments
