// Evaluation of a checkpoint of any task, rebuilt from the checkpoint alone (its stored config and weights).
//   toy    sampled against true moments of the conditional distribution (train/toy_task.h)
//   disk   the RMSE table of eval/disk_eval.h on a split, with report files
//   kitti  the fold's held-out (or validation) sequences: dead reckoning, the sensor alone and the checkpoint's
//          method (eval/kitti_eval.h)
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "train/trainer.h"

namespace dnd::eval {

struct Evaluation {
  std::string checkpoint;
  std::string weights;  // "ema" or "raw"
  int64_t step = 0;
  std::vector<train::MetricRow> rows;
};

// Loads a toy-task checkpoint, rebuilds its model from the stored config, loads the EMA weights (or the raw
// ones when `use_raw`), and runs the task's evaluation with a generator seeded from the config.
Evaluation evaluate_checkpoint(const std::string& checkpoint_path, bool use_raw);

// Plain-text table of the rows (one column per key).
std::string format_table(const std::vector<train::MetricRow>& rows);

struct EvalRequest {
  bool use_raw = false;                // the raw weights instead of the EMA ones
  std::string split = "test";          // disk: test, val or train; kitti: test (held out) or val
  int64_t max_trajectories = 0;        // disk: the first N sequences only; 0 = all
  std::string out_dir;                 // report folder; empty = the task's default beside the run folder
  std::vector<std::string> overrides;  // disk: key=value settings applied to the stored config
};

// Evaluates `checkpoint` as its task does, writes the task's report files, and returns the printable
// report. Throws dnd::Error naming the checkpoint where the request does not fit its task.
std::string evaluate_checkpoint_report(const std::string& checkpoint, const EvalRequest& request);

}  // namespace dnd::eval
