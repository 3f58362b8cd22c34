#include "eval/evaluate.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include "eval/disk_eval.h"
#include "eval/kitti_eval.h"
#include "src/core/check.h"
#include "src/core/rng.h"
#include "train/toy_task.h"

namespace dnd::eval {

Evaluation evaluate_checkpoint(const std::string& checkpoint_path, bool use_raw) {
  const Checkpoint c = load_checkpoint(checkpoint_path);
  const Config config = parse_config(c.config_yaml, checkpoint_path + " [config]");
  DND_CHECK(config.task == "toy", checkpoint_path, ": evaluation of task '", config.task,
            "' is not built yet");
  train::ToyTask task(config);
  load_checkpoint_weights(task.model(), c, use_raw, checkpoint_path);
  task.model().eval();
  at::Generator generator = make_cpu_generator(derive_seed(config.seed, "eval"));
  return {checkpoint_path, use_raw ? "raw" : "ema", c.step, task.evaluate(task.model(), generator)};
}

std::string format_table(const std::vector<train::MetricRow>& rows) {
  if (rows.empty()) return "(no rows)\n";
  std::string out;
  for (const auto& kv : rows.front()) out += fmt::format("{:>14}", kv.first);
  out += "\n";
  for (const auto& row : rows) {
    for (const auto& kv : row) out += fmt::format("{:>14.4f}", kv.second);
    out += "\n";
  }
  return out;
}

std::string evaluate_checkpoint_report(const std::string& checkpoint, const EvalRequest& request) {
  const auto task = parse_config(load_checkpoint(checkpoint).config_yaml, checkpoint + " [config]").task;
  if (task != "disk" && !request.overrides.empty()) {
    throw Error("config overrides are supported for disk checkpoints only; '" + checkpoint + "' is of task '" +
                task + "'");
  }
  if (task == "disk") {
    const auto e = evaluate_disk_checkpoint(checkpoint, request.use_raw, request.split, request.max_trajectories,
                                            request.out_dir, request.overrides);
    return disk_table_markdown(e);
  }
  if (task == "kitti") {
    DND_CHECK(request.split == "test" || request.split == "val", "kitti checkpoints are evaluated on the fold's "
              "test or val sequences, not '", request.split, "'");
    const auto [result, out_dir] = evaluate_kitti_checkpoint(checkpoint, request.use_raw, request.out_dir, request.split);
    return fmt::format("{}({} weights; report in {})\n", kitti_fold_markdown(result),
                       request.use_raw ? "raw" : "EMA", out_dir);
  }
  const auto e = evaluate_checkpoint(checkpoint, request.use_raw);
  return fmt::format("{} (step {}, {} weights)\n{}", e.checkpoint, e.step, e.weights, format_table(e.rows));
}

}  // namespace dnd::eval
