#include "eval/periodic_eval.h"

#include <torch/torch.h>

#include <memory>

#include "eval/disk_eval.h"
#include "eval/kitti_eval.h"
#include "eval/plots.h"
#include "src/core/check.h"
#include "src/core/rng.h"
#include "src/filters/disk_methods.h"
#include "src/filters/kitti_methods.h"

namespace dnd::eval {
namespace {

// Evenly spread picks of at most `limit` (0 = all) of `windows`.
std::vector<datasets::KittiWindow> spread(const std::vector<datasets::KittiWindow>& windows, int64_t limit) {
  const auto n = static_cast<int64_t>(windows.size());
  if (limit == 0 || limit >= n) return windows;
  std::vector<datasets::KittiWindow> picked;
  for (int64_t i = 0; i < limit; ++i) picked.push_back(windows[static_cast<size_t>(i * n / limit)]);
  return picked;
}

template <class Impl>
std::shared_ptr<Impl> as(torch::nn::Module& module, const char* what) {
  auto typed = std::dynamic_pointer_cast<Impl>(module.shared_from_this());
  DND_CHECK(typed, "evaluation during training: the model is not a ", what);
  return typed;
}

}  // namespace

train::PeriodicEvaluation disk_periodic_evaluation(const Config& config) {
  if (config.train.eval_every == 0) return {};
  return [config](torch::nn::Module& module) -> std::vector<train::MetricRow> {
    models::DiskModel model(as<models::DiskModelImpl>(module, "DiskModel"));
    const auto split = disk_watch_split(config);
    const auto filter = filters::make_disk_watch_filter(model, config, derive_seed(config.seed, "eval/" + split));
    const auto e = evaluate_disk(*filter, "", config, split, config.train.eval_max, kDiskEvalBatch, "", 0);
    return {{{"rmse_px", e.summary.front().rmse_mean},
             {"rmse_visible_px", e.rmse_visible_frames},
             {"rmse_occluded_px", e.rmse_occluded_frames}}};
  };
}

train::PeriodicEvaluation kitti_periodic_evaluation(const Config& config) {
  if (config.train.eval_every == 0) return {};
  const auto fold = datasets::kitti_fold(config.kitti.data.folds, config.kitti.data.fold,
                                         config.kitti.data.val_sequences);
  if (fold.val.empty()) return {};  // the held-out sequence is the test split: never watched
  auto val = std::make_shared<std::vector<datasets::KittiTrajectory>>(
      datasets::KittiReader(config.kitti.data).load_all(fold.val));
  const auto windows = spread(datasets::disjoint_windows(*val, config.kitti.data.eval_window), config.train.eval_max);
  DND_CHECK(!windows.empty(), "train.eval_every: the validation sequences of fold ", fold.index,
            " are shorter than one evaluation window (kitti.data.eval_window = ", config.kitti.data.eval_window,
            "); set train.eval_every 0");
  return [config, val, windows](torch::nn::Module& module) -> std::vector<train::MetricRow> {
    models::KittiModel model(as<models::KittiModelImpl>(module, "KittiModel"));
    const auto name = config.train.stage == 0 ? std::string("sensor") : std::string(name_of(config.kitti.method));
    auto filter = filters::make_kitti_filter(name, model, config, derive_seed(config.seed, "eval/kitti"));
    const auto score = kitti_method_score("", evaluate_kitti_windows(*filter, *val, windows));
    return {{{"val_m_per_m", score.m_per_m}, {"val_deg_per_m", score.deg_per_m}}};
  };
}

std::string disk_watch_split(const Config& config) {
  return config.disk.generator.validation_sequences > 0 ? "val" : "test";
}

train::TrainOutcome train_with_evaluations(const Config& config, train::TrainingTask& task,
                                           const train::PeriodicEvaluation& periodic,
                                           const train::FinalEvaluation& final_evaluation,
                                           int64_t max_steps_this_call, bool quiet) {
  auto outcome = train::run_training(config, task, max_steps_this_call, quiet, periodic, final_evaluation);
  if (outcome.rank == 0) plot_training_curves(config.train.run_dir, config.name + " (" + config.train.run_dir + ")");
  return outcome;
}

}  // namespace dnd::eval
