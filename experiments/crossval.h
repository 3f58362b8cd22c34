// `dnd crossval CONFIG`: k-fold cross-validation of the KITTI filters (docs/design.md §11).
//
// Per fold k the stage chain kitti.crossval.{stages, steps, lr} is trained, each stage in
// <crossval.run_dir>/fold_k/stage_S starting from the previous stage's checkpoint, then the fold is evaluated
// (dead reckoning, the sensor alone from stage 0, DnD after every later stage) into fold_k/result.json.
// A fold with result.json is finished and skipped; an interrupted stage resumes from its latest checkpoint.
//
// Each fold is an independent process (`dnd crossval CONFIG --fold k`), so a scheduler can run one fold per
// job, e.g. a Slurm array `--array=0-9` running `dnd crossval CONFIG --fold $SLURM_ARRAY_TASK_ID`, followed
// by `dnd crossval CONFIG --aggregate` once all have finished. Without --fold the command starts the
// unfinished folds itself, kitti.crossval.parallel at a time, and aggregates: crossval.md, crossval.json
// and crossval.png in the run folder.
#pragma once

#include <string>
#include <vector>

#include "eval/kitti_eval.h"

namespace dnd::experiments {

struct CrossvalOptions {
  std::string config_path;
  std::vector<std::string> overrides;
  int64_t parallel = 0;      // folds at once; 0 = kitti.crossval.parallel
  int64_t threads = -1;      // intra-op threads per fold process; -1 = cores / parallel
  bool quiet = false;        // no progress display in fold processes
  std::string executable;    // this program, started once per fold
};

// The config of stage index `i` of fold `fold` (overrides applied, run folder and init_from set).
Config crossval_stage_config(const CrossvalOptions& options, int64_t fold, size_t i);

// Trains and evaluates one fold in this process; returns its result (read back when already finished).
eval::KittiFoldResult run_crossval_fold(const CrossvalOptions& options, int64_t fold);

// Runs every unfinished fold as a child process, then aggregates all folds (an unfinished fold is an error
// that names its log). Writes crossval.md, crossval.json and crossval.png into kitti.crossval.run_dir.
struct CrossvalSummary {
  std::vector<eval::KittiCrossvalRow> rows;
  std::vector<eval::KittiFoldResult> folds;
};
CrossvalSummary run_crossval(const CrossvalOptions& options, bool aggregate_only);

}  // namespace dnd::experiments
