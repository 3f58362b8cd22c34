#include "experiments/tasks.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <filesystem>

#include "datasets/kitti_dataset.h"
#include "eval/disk_eval.h"
#include "eval/kitti_eval.h"
#include "eval/kitti_probe.h"
#include "eval/periodic_eval.h"
#include "experiments/disk_benchmark.h"
#include "experiments/disk_table.h"
#include "experiments/kitti_benchmark.h"
#include "experiments/kitti_table.h"
#include "models/conditional_unet1d.h"
#include "models/kitti_model.h"
#include "src/core/check.h"
#include "src/core/rng.h"
#include "src/filters/disk_methods.h"
#include "src/filters/kitti_methods.h"
#include "train/disk_task.h"
#include "train/kitti_task.h"
#include "train/toy_task.h"

namespace dnd::experiments {
namespace {

template <class Task>
std::unique_ptr<train::TrainingTask> make_task(const Config& config) {
  return std::make_unique<Task>(config);
}

std::string parameter_count(train::TrainingTask& task) {
  return fmt::format("parameters: {}", models::count_parameters(task.model()));
}

std::string toy_report(const std::string& checkpoint, const eval::EvalRequest& request) {
  DND_CHECK(request.overrides.empty(), "config overrides are supported for disk and kitti checkpoints; '",
            checkpoint, "' is of task toy");
  const auto e = evaluate_toy_checkpoint(checkpoint, request.use_raw);
  return fmt::format("{} (step {}, {} weights)\n{}", e.checkpoint, e.step, e.weights,
                     eval::format_table(e.rows));
}

std::string disk_report(const std::string& checkpoint, const eval::EvalRequest& request) {
  DND_CHECK(!request.linear_probe, "--linear-probe is for KITTI checkpoints; ", checkpoint, " is a disk one");
  const auto e = eval::evaluate_disk_checkpoint(checkpoint, request.use_raw, request.split,
                                                request.max_trajectories, request.out_dir, request.overrides);
  return eval::disk_evaluation_markdown(e);
}

std::string kitti_report(const std::string& checkpoint, const eval::EvalRequest& request) {
  DND_CHECK(request.split == "test" || request.split == "val",
            "kitti checkpoints are evaluated on the fold's "
            "test or val sequences, not '",
            request.split, "'");
  if (request.linear_probe) {
    const std::string out_dir =
        request.out_dir.empty()
            ? (std::filesystem::path(checkpoint).parent_path().parent_path() / ("eval_" + request.split)).string()
            : request.out_dir;
    const auto probe =
        eval::kitti_linear_probe(checkpoint, request.split, request.use_raw, request.overrides, out_dir);
    return fmt::format("{}({} weights; {}/linear_probe.json)\n", eval::kitti_probe_markdown(probe),
                       request.use_raw ? "raw" : "EMA", out_dir);
  }
  const auto [result, out_dir] =
      eval::evaluate_kitti_checkpoint(checkpoint, request.use_raw, request.out_dir, request.split, request.overrides);
  std::string overrides;
  for (const auto& o : request.overrides) overrides += (overrides.empty() ? "" : ", ") + o;
  return fmt::format("{}({} weights; report in {})\n{}", eval::kitti_fold_markdown(result),
                     request.use_raw ? "raw" : "EMA", out_dir,
                     overrides.empty() ? "" : "Config overrides: " + overrides + ".\n");
}

train::FinalEvaluation no_final_evaluation(const Config&) {
  return {};
}

// The preset a table run wrote its files for: the recorded part with --recorded (table_runs.h).
TablePreset table_part_written(const TablePreset& preset, const TableOptions& options) {
  return options.recorded_only ? recorded_table_part(preset, select_rows(preset, options.rows)).preset : preset;
}

const std::vector<TaskSpec> kTasks = {
    {Task::kToy,
     make_task<train::ToyTask>,
     [](const Config& config) { return train::ToyTask(config).make_model_copy(); },
     parameter_count,
     [](const Config&) { return train::PeriodicEvaluation{}; },
     [](const Config& config) {
       return train::FinalEvaluation([config](torch::nn::Module& model, at::Generator& generator) {
         return train::toy_moment_rows(model, config, generator);
       });
     },
     [](const Config&) { return std::string(); },
     toy_report,
     nullptr,
     nullptr,
     nullptr,
     {},
     nullptr,
     nullptr},
    {Task::kDisk,
     make_task<train::DiskTask>,
     [](const Config& config) -> std::shared_ptr<torch::nn::Module> { return filters::make_disk_model(config).ptr(); },
     parameter_count,
     eval::disk_periodic_evaluation,
     no_final_evaluation,
     eval::disk_watch_split,
     disk_report,
     [](const TablePreset& preset, const TableOptions& options) {
       const auto rows = run_disk_table(preset, options);
       return disk_table_markdown(table_part_written(preset, options), rows);
     },
     disk_table_val_score,
     evaluate_disk_table_row,
     {{"filter", disk_benchmarks},
      {"sensor", disk_sensor_benchmarks},
      {"train_steps", disk_training_benchmarks},
      {"training", training_epoch_benchmarks}},
     filters::check_disk_filter,
     nullptr},
    {Task::kKitti,
     make_task<train::KittiTask>,
     [](const Config& config) -> std::shared_ptr<torch::nn::Module> { return filters::make_kitti_model(config).ptr(); },
     [](train::TrainingTask& task) {
       return models::kitti_parameter_report(dynamic_cast<models::KittiModelImpl&>(task.model()));
     },
     eval::kitti_periodic_evaluation,
     no_final_evaluation,
     [](const Config& config) { return std::string(config.kitti.data.val_sequences > 0 ? "val" : "test"); },
     kitti_report,
     [](const TablePreset& preset, const TableOptions& options) {
       const auto rows = run_kitti_table(preset, options);
       return kitti_table_markdown(table_part_written(preset, options), rows);
     },
     kitti_table_val_score,
     evaluate_kitti_table_row,
     {{"filter", kitti_benchmarks}},
     filters::check_kitti_filter,
     [](const Config& config) { return datasets::kitti_fold_count(config.kitti.data.folds); }},
};

}  // namespace

const TaskSpec& task_spec(Task task) {
  for (const auto& t : kTasks)
    if (t.task == task) return t;
  throw Error(str_cat("task '", task, "' has no entry in experiments/tasks.cpp"));
}

train::TrainOutcome train_config(const Config& config, int64_t max_steps_this_call, bool quiet) {
  const auto& spec = task_spec(config.task);
  const auto task = spec.make_training_task(config);
  return eval::train_with_evaluations(config, *task, spec.periodic_evaluation(config),
                                      spec.final_evaluation(config), max_steps_this_call, quiet);
}

std::string evaluate_checkpoint_report(const std::string& checkpoint, const eval::EvalRequest& request) {
  const auto config = parse_config(load_checkpoint(checkpoint).config_yaml, checkpoint + " [config]");
  return task_spec(config.task).evaluate_report(checkpoint, request);
}

ToyEvaluation evaluate_toy_checkpoint(const std::string& checkpoint_path, bool use_raw) {
  const Checkpoint c = load_checkpoint(checkpoint_path);
  const Config config = parse_config(c.config_yaml, checkpoint_path + " [config]");
  require_task(config, Task::kToy, checkpoint_path);
  train::ToyTask task(config);
  load_checkpoint_weights(task.model(), c, use_raw, checkpoint_path);
  task.model().eval();
  at::Generator generator = make_cpu_generator(derive_seed(config.seed, "eval"));
  return {checkpoint_path, use_raw ? "raw" : "ema", c.step,
          train::toy_moment_rows(task.model(), config, generator)};
}

}  // namespace dnd::experiments
