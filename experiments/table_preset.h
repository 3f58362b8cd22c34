// A table preset (configs/{disk,kitti}/table_*.yaml): the training runs and the rows of `dnd table`.
//   table: {name, run_dir, data: FILE (the config whose data every run uses, and whose task is the table's;
//           `dnd generate-disks PRESET` / `dnd generate-kitti PRESET` writes it), eval_trajectories (disk;
//           0 = all), folds (kitti: the folds, default all), parallel (runs at once; 1 = in this process),
//           set: [key=value, ...] (overrides of every run, before its own)}
//   runs:  NAME: {config: FILE (relative to the preset), after: RUN (its checkpoint is train.init_from),
//                 set: [key=value, ...] (overrides)}
//   rows:  - {name: the paper's row name, run: RUN, set: [key=value evaluation overrides], paper: "0.678 ± 0.050",
//            kitti also paper_deg: the paper's deg/m; filter: the filter to build from the run's checkpoint
//            (default its method's; "sensor": the sensor alone; src/filters/{disk,kitti}_methods.h)}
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
  std::vector<std::string> overrides;  // table.set: applied to every run first
  std::vector<TableRun> runs;
  std::vector<TableRowSpec> rows;
  const TableRun& run(const std::string& name) const;
};

// Whether `path` is a YAML file with a top-level `table:` key.
bool is_table_preset(const std::string& path);

// Reads a table preset; errors name the file and the key. Each row's `set:` and `filter:` are checked against
// its run's config (on the first fold) here, before anything trains.
TablePreset load_table_preset(const std::string& path);

// The resolved config of a run on `fold` (kitti; -1 for disk): its file, its overrides, kitti.data.fold,
// train.run_dir and (after a run) train.init_from, the same fold's checkpoint of that run.
Config table_run_config(const TablePreset& preset, const TableRun& run, int64_t fold = -1);

// Where run `run` trains: <run_dir>/runs/<run> (disk), <run_dir>/runs/<run>/fold_K (kitti).
std::filesystem::path table_run_folder(const TablePreset& preset, const std::string& run, int64_t fold = -1);

}  // namespace dnd::experiments
