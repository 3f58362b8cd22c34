// `dnd table PRESET`: every row of the paper's disk table (Table II) from one command.
// A table preset (experiments/table_preset.h) lists training runs and rows.
// Each run trains in <run_dir>/runs/NAME (its own process with parallel > 1: `dnd table PRESET --run NAME`,
// which a cluster can also run as one job per run); a run whose checkpoint has reached train.steps is
// finished and skipped, an interrupted one resumes. Then every row's last checkpoint is evaluated once on the
// test split (the same evaluation seed for every row) into <run_dir>/rows/<row>/, and the table is written
// to <run_dir>/table.{md,json,csv}: per row the RMSE, the paper's "±", the standard error, visible / occluded
// RMSE, the val RMSE (where the data has a val split), parameters, training time and the paper's number. Plots
// (eval/plots.h, CSV and gnuplot script beside each PNG): table_bars.png (RMSE beside the paper's),
// trajectories/trajectory_NNN.png (the first test trajectories with every row overlaid) and every run's
// runs/NAME/training.png. The process model and the occlusion reference close the table. Model selection never looks at
// this table: every run's choices are made on the val split (its evaluations during training watch val).
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "experiments/table_runs.h"

namespace dnd::experiments {

struct DiskTableRow {
  std::string name, paper;
  std::string kind = "filter";  // "filter", or "reference" (the sensor alone, dead reckoning, the truth)
  double rmse = 0, spread = 0, se = 0, rmse_visible = 0, rmse_occluded = 0;  // test split, pixels
  double val_rmse = std::nan("");  // the same on the val split; NaN where the data has none
  int64_t parameters = 0;
  double train_seconds = -1;  // -1: unknown (trained outside the table)
};

// Trains what the selected rows need, evaluates them and writes the table; returns its rows.
std::vector<DiskTableRow> run_disk_table(const TablePreset& preset, const TableOptions& options);

std::string disk_table_markdown(const TablePreset& preset, const std::vector<DiskTableRow>& rows);

}  // namespace dnd::experiments
