// The tasks, each declared once: how it trains (its TrainingTask), how its model is described, what the
// evaluation during training watches, how a checkpoint of it is evaluated, its table and its benchmark
// groups. `dnd train`, `dnd eval`, `dnd table`, `dnd crossval` and `dnd bench` read these entries instead of
// comparing task names.
//   toy    the update step alone on a bimodal conditional distribution (train/toy_task.h)
//   disk   every method of the disk table (train/disk_task.h, src/filters/disk_methods.h)
//   kitti  stages 0-3 of every KITTI method (train/kitti_task.h, src/filters/kitti_methods.h)
// Adding a task: its value in Task (src/core/config/choices.h) with its config section (src/core/config/), a
// TrainingTask in train/, its filters' method list in src/filters/, and its entry in tasks.cpp.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "eval/evaluate.h"
#include "experiments/benchmark.h"
#include "experiments/table_runs.h"
#include "src/core/config.h"
#include "train/trainer.h"

namespace dnd::experiments {

// `dnd bench CONFIG --what WHAT` rows of a task.
struct BenchGroup {
  const char* what;
  std::vector<BenchResult> (*run)(const Config& config, double min_seconds);
};

struct TaskSpec {
  Task task;
  std::unique_ptr<train::TrainingTask> (*make_training_task)(const Config& config);  // seeds, model, data
  std::shared_ptr<torch::nn::Module> (*make_model)(const Config& config);           // the model alone
  std::string (*describe_model)(train::TrainingTask& task);                // e.g. its parameter counts
  train::PeriodicEvaluation (*periodic_evaluation)(const Config& config);  // empty: none
  train::FinalEvaluation (*final_evaluation)(const Config& config);        // empty: none
  // The split `dnd train` evaluates the final checkpoint on ("" = the task's own final evaluation).
  std::string (*final_split)(const Config& config);
  // Evaluates a checkpoint of the task as `dnd eval` asks, writes its report files, returns the report.
  std::string (*evaluate_report)(const std::string& checkpoint, const eval::EvalRequest& request);
  // Runs a table preset of the task (trains what is missing) and returns table.md; null: the task has none.
  std::string (*run_table)(const TablePreset& preset, const TableOptions& options);
  // A table grid point's validation score (lower is better), its reports in out_dir; null: no grids.
  double (*table_val_score)(const TablePreset& preset, const Config& config, const std::string& checkpoint,
                            const std::string& out_dir);
  // Evaluates a table row on its finished final job of `seed` on `fold` and records the results
  // (experiments/table_runs.h, record_row_evaluation); null: no tables.
  void (*evaluate_table_row)(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold);
  std::vector<BenchGroup> bench;  // "filter" also runs with --what all
  // Throws unless a table row may name filter `name` for a run of `config` (src/filters/*_methods.h).
  void (*check_filter)(const std::string& name, const Config& config);
  // The cross-validation folds of a config's data (a table runs each row on each); null: the task has none.
  int64_t (*fold_count)(const Config& config);
};

const TaskSpec& task_spec(Task task);

// The task's TrainingTask for `config`, trained with its evaluation during training (eval/periodic_eval.h).
train::TrainOutcome train_config(const Config& config, int64_t max_steps_this_call, bool quiet);

// `dnd eval`: the report of `checkpoint` by its stored task. Throws dnd::Error naming the checkpoint where
// the request does not fit its task.
std::string evaluate_checkpoint_report(const std::string& checkpoint, const eval::EvalRequest& request);

// The toy task's evaluation of a checkpoint, rebuilt from it alone: sampled against true moments.
struct ToyEvaluation {
  std::string checkpoint;
  std::string weights;  // "ema" or "raw"
  int64_t step = 0;
  std::vector<train::MetricRow> rows;
};
ToyEvaluation evaluate_toy_checkpoint(const std::string& checkpoint_path, bool use_raw);

}  // namespace dnd::experiments
