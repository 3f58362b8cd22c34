// What `dnd eval` asks of a checkpoint's evaluation, and the plain-text table of metric rows. Each task's
// evaluation of a checkpoint is its own (eval/disk_eval.h, eval/kitti_eval.h, the toy task's moments); the
// task registry (experiments/tasks.h) picks it by the checkpoint's task.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "train/trainer.h"

namespace dnd::eval {

struct EvalRequest {
  bool use_raw = false;                // the raw weights instead of the EMA ones
  std::string split = "test";          // disk: test, val or train; kitti: test (held out) or val
  int64_t max_trajectories = 0;        // disk: the first N sequences only; 0 = all
  std::string out_dir;                 // report folder; empty = the task's default beside the run folder
  std::vector<std::string> overrides;  // disk, kitti: key=value settings applied to the stored config
  bool linear_probe = false;           // kitti: the linear probe of the CNN's features instead (kitti_probe.h)
};

// Plain-text table of the rows (one column per key).
std::string format_table(const std::vector<train::MetricRow>& rows);

}  // namespace dnd::eval
