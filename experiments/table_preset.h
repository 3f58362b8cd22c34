// A table preset (configs/{disk,kitti}/table_*.yaml): the training runs and the rows of `dnd table`.
//   table: {name, run_dir, data: FILE (the config whose data every run uses, and whose task is the table's;
//           `dnd generate-disks PRESET` / `dnd generate-kitti PRESET` writes it), eval_trajectories (disk;
//           0 = all), folds (kitti: the folds, default all), parallel (runs at once; 1 = in this process),
//           set: [key=value, ...] (overrides of every run, before its own),
//           seeds: [0, 1, 2] (every run trains once per seed, `seed=S`; default: once, with its config's seed),
//           grid_points: G (every run that trains lists exactly G grid points; default 0: no grids),
//           grid_fraction: f (a grid point trains f of the run's train.steps; default 1),
//           belief_samples: N (diffusion.belief_samples of a DnD row's test evaluation, its belief scored;
//           default 16, 0 = none)}
//   runs:  NAME: {config: FILE (relative to the preset), after: RUN (its checkpoint is train.init_from),
//                 set: [key=value, ...] (overrides),
//                 grid: [[key=value, ...], ...] (the points searched, each a list of overrides after set:),
//                 grid_fraction: f (this run's grid points train f of its steps; default table.grid_fraction)}
//   rows:  - {name: the paper's row name, run: RUN, set: [key=value evaluation overrides], paper: "0.678 ± 0.050",
//            kitti also paper_deg: the paper's deg/m; filter: the filter to build from the run's checkpoint
//            (default its method's; "sensor": the sensor alone; src/filters/{disk,kitti}_methods.h)}
//   claims: - "ROW A < ROW B"  (an ordering the paper claims: A's error below B's; "<=": A not worse than B),
//            each a line of table.md with its paired difference (experiments/table_statistics.h)
//   extends: FILE (optional, a preset in the same folder): the table on other data with the same protocol. The
//            parent's table keys, runs, rows and claims, under this file's: its table keys replace the parent's
//            one by one, a run of its own replaces the parent's run of that name, its rows or claims the
//            parent's list; configs: {PARENT_CONFIG: CONFIG, ...} renames the config of every parent run
//            that uses PARENT_CONFIG (configs/kitti/table_hard_cpu.yaml: table_cpu.yaml on the hard set).
// The protocol of grids and seeds (experiments/table_runs.h): each point of a run's grid trains on the first
// seed at grid_fraction of the steps, starting from the first seed's final run of its `after`; the point
// with the lowest validation score (disk: val RMSE; KITTI: per fold, that fold's validation m/m) is chosen,
// and the run then trains at the chosen point on every seed, each from the same seed's `after`. Test data is
// evaluated only for those final runs.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "src/core/config.h"

namespace dnd::experiments {

struct TableRun {
  std::string name, config_path, after;
  std::vector<std::string> overrides;
  std::vector<std::vector<std::string>> grid;  // empty: no search
  double grid_fraction = 0;                     // runs.NAME.grid_fraction; 0: table.grid_fraction
};

// "better < worse" (strict: the paired difference exceeds 2 SE) or "better <= worse" (not worse by 2 SE).
struct TableClaim {
  std::string better, worse;
  bool strict = true;
  std::string text() const;  // as written in the preset
};

struct TableRowSpec {
  std::string name, run, paper, paper_deg, filter;
  std::vector<std::string> eval_overrides;
};

struct TablePreset {
  std::string path, name, run_dir, data_config;
  Task task = Task::kDisk;
  int64_t eval_trajectories = 0, parallel = 1;
  std::vector<int64_t> folds;  // kitti: the cross-validation folds; disk: {-1}
  std::vector<int64_t> seeds;  // table.seeds; empty: one run per run, with its config's seed
  int64_t grid_points = 0;     // table.grid_points
  double grid_fraction = 1;    // table.grid_fraction
  int64_t belief_samples = 16;  // table.belief_samples
  std::vector<std::string> overrides;  // table.set: applied to every run first
  std::vector<TableRun> runs;
  std::vector<TableRowSpec> rows;
  std::vector<TableClaim> claims;
  const TableRun& run(const std::string& name) const;
  // The fraction of its steps that the run's grid points train: its own grid_fraction, else the table's.
  double run_grid_fraction(const std::string& name) const;
  // The seeds every run trains on: table.seeds, or {-1} (the config's own seed) without them.
  std::vector<int64_t> run_seeds() const;
};

// The reference rows a table of `task` adds by itself (no run trains them; claims may name them): KITTI's
// dead reckoning; the disk task's process model and the truth where visible.
const std::vector<std::string>& table_reference_row_names(Task task);

// Whether `path` is a YAML file with a top-level `table:` key.
bool is_table_preset(const std::string& path);

// Reads a table preset; errors name the file and the key. Each row's `set:` and `filter:` are checked against
// its run's config (on the first fold) here, before anything trains.
TablePreset load_table_preset(const std::string& path);

// The overrides of a run before its seed and folders (experiments/table_runs.h adds each job's): table.set,
// its own set, then `grid_point` of its grid (-1: none) and kitti.data.fold (fold >= 0).
std::vector<std::string> table_run_overrides(const TablePreset& preset, const TableRun& run, int64_t grid_point,
                                             int64_t fold);
// The run's config file with `overrides`; refuses a task other than the table's.
Config table_run_config_with(const TablePreset& preset, const TableRun& run, std::vector<std::string> overrides);
// The config of table_run_overrides (train.init_from, where the run has an `after`, names that run's folder),
// for the checks at load time and for `dnd config show`.
Config table_run_base_config(const TablePreset& preset, const TableRun& run, int64_t grid_point = -1,
                             int64_t fold = -1);

}  // namespace dnd::experiments
