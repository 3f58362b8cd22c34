// Evaluation of a checkpoint, rebuilt from the checkpoint alone (its stored config and weights).
#pragma once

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

// Loads `checkpoint_path`, rebuilds the task's model from the stored config, loads the EMA weights (or
// the raw ones when `use_raw`), and runs the task's evaluation with a generator seeded from the config.
Evaluation evaluate_checkpoint(const std::string& checkpoint_path, bool use_raw);

// Plain-text table of the rows (one column per key).
std::string format_table(const std::vector<train::MetricRow>& rows);

}  // namespace dnd::eval
