#include "experiments/crossval.h"

#include <fmt/format.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <thread>
#include <vector>

#include "eval/periodic_eval.h"
#include "experiments/stale_runs.h"
#include "experiments/tasks.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/processes.h"
#include "train/trainer.h"

namespace dnd::experiments {

using namespace eval;
namespace {

namespace fs = std::filesystem;

fs::path fold_dir(const Config& base, int64_t fold) {
  return fs::path(base.kitti.crossval.run_dir) / ("fold_" + std::to_string(fold));
}

}  // namespace

Config crossval_stage_config(const CrossvalOptions& options, int64_t fold, size_t i) {
  const Config base = load_config(options.config_path, options.overrides);
  const auto& x = base.kitti.crossval;
  DND_CHECK(i < x.stages.size(), "crossval: stage index ", i, " out of range");
  auto stage_dir = [&](size_t k) { return (fold_dir(base, fold) / ("stage_" + std::to_string(x.stages[k]))).string(); };
  std::vector<std::string> overrides = options.overrides;
  overrides.push_back("kitti.data.fold=" + std::to_string(fold));
  overrides.push_back("train.stage=" + std::to_string(x.stages[i]));
  overrides.push_back("train.steps=" + std::to_string(x.steps[i]));
  overrides.push_back(fmt::format("optim.lr={}", x.lr[i]));
  overrides.push_back("train.run_dir=" + stage_dir(i));
  overrides.push_back("train.init_from=" + (i == 0 ? std::string("''") : train::latest_checkpoint_path(stage_dir(i - 1))));
  return load_config(options.config_path, overrides);
}

KittiFoldResult run_crossval_fold(const CrossvalOptions& options, int64_t fold) {
  const Config base = load_config(options.config_path, options.overrides);
  Config eval_config = base;
  eval_config.kitti.data.fold = fold;
  // The fold's result is keyed by every stage's resolved config and the evaluation's (result.config.yaml
  // beside it): reused for those only; a result of other settings is refused with the difference.
  std::vector<Config> stages;
  std::string key = to_yaml(eval_config);
  for (size_t i = 0; i < base.kitti.crossval.stages.size(); ++i) {
    stages.push_back(crossval_stage_config(options, fold, i));
    key += "---\n" + to_yaml(stages.back());
  }
  const auto result_path = fold_dir(base, fold) / "result.json", key_path = fold_dir(base, fold) / "result.config.yaml";
  if (fs::exists(result_path) && fs::exists(key_path)) {
    std::ifstream in(key_path);
    const std::string stored((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    DND_CHECK(stored == key, "crossval: ", result_path.string(), " came from other settings than asked now; delete ",
              fold_dir(base, fold).string(), " to train and evaluate the fold again", differing_lines(stored, key));
    return read_kitti_fold_result(result_path.string());
  }
  std::string sensor;
  std::vector<LabelledCheckpoint> dnd;
  for (const Config& stage : stages) {
    const auto stage_checkpoint = train::latest_checkpoint_path(stage.train.run_dir);
    // A stage trained with other settings is refused, never reused; a finished one is not trained again.
    const int64_t trained =
        !fs::exists(stage_checkpoint)
            ? -1
            : require_trained_with(stage, stage_checkpoint, fmt::format("crossval: fold {} stage {}", fold, stage.train.stage),
                                   "delete " + stage.train.run_dir + " (and the later stages) to train it again");
    if (trained < stage.train.steps) {
      std::fprintf(stderr, "fold %lld: stage %lld, %lld steps -> %s\n", static_cast<long long>(fold),
                   static_cast<long long>(stage.train.stage), static_cast<long long>(stage.train.steps),
                   stage.train.run_dir.c_str());
      const auto outcome = train_config(stage, 0, options.quiet);
      DND_CHECK(outcome.finished, "crossval: fold ", fold, " stage ", stage.train.stage, " did not finish");
    }
    const auto checkpoint = train::latest_checkpoint_path(stage.train.run_dir);
    if (stage.train.stage == 0) {
      sensor = checkpoint;
    } else {
      dnd.push_back({kitti_dnd_label(stage), checkpoint, {}});
    }
  }
  const auto result = evaluate_kitti_fold(eval_config, sensor, dnd, false, fold_dir(base, fold).string());
  write_file_atomically(key_path.string(), [&](std::ostream& os) { os << key; });
  std::printf("%s", kitti_fold_markdown(result).c_str());
  return result;
}

CrossvalSummary run_crossval(const CrossvalOptions& options, bool aggregate_only) {
  const Config base = load_config(options.config_path, options.overrides);
  const int64_t folds = datasets::kitti_fold_count(base.kitti.data.folds);
  const int64_t parallel = std::max<int64_t>(1, options.parallel > 0 ? options.parallel : base.kitti.crossval.parallel);
  const int64_t cores = std::max<int64_t>(1, std::thread::hardware_concurrency());
  const int64_t threads = options.threads >= 0 ? options.threads : std::max<int64_t>(1, cores / parallel);
  const auto t0 = std::chrono::steady_clock::now();
  if (!aggregate_only) {
    std::vector<int64_t> todo;
    for (int64_t k = 0; k < folds; ++k) {
      if (!fs::exists(fold_dir(base, k) / "result.json")) todo.push_back(k);
    }
    std::fprintf(stderr, "crossval: %lld of %lld folds to run, %lld at a time, %lld threads each; logs in %s/fold_K/log.txt\n",
                 static_cast<long long>(todo.size()), static_cast<long long>(folds), static_cast<long long>(parallel),
                 static_cast<long long>(threads), base.kitti.crossval.run_dir.c_str());
    std::vector<ProcessJob> jobs;
    for (const int64_t k : todo) {
      std::vector<std::string> args{options.executable, "crossval", options.config_path};
      args.insert(args.end(), options.overrides.begin(), options.overrides.end());
      args.insert(args.end(), {"--fold", std::to_string(k), "--threads", std::to_string(threads), "--quiet"});
      jobs.push_back({args, (fold_dir(base, k) / "log.txt").string()});
    }
    std::vector<std::string> failed;
    run_processes(jobs, parallel, [&](size_t i, bool ok, double) {
      const double minutes = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / 60;
      if (ok) {
        std::fprintf(stderr, "crossval: fold %lld finished (%.1f min since start)\n", static_cast<long long>(todo[i]),
                     minutes);
      } else {
        failed.push_back(jobs[i].log);
        std::fprintf(stderr, "crossval: fold %lld FAILED, see %s\n", static_cast<long long>(todo[i]),
                     failed.back().c_str());
      }
    });
    DND_CHECK(failed.empty(), "crossval: ", failed.size(), " fold(s) failed; see ", failed.front(),
              " and rerun the same command (finished folds are kept)");
  }
  std::vector<KittiFoldResult> results;
  for (int64_t k = 0; k < folds; ++k) {
    const auto path = fold_dir(base, k) / "result.json";
    DND_CHECK(fs::exists(path), "crossval: fold ", k, " has no result (", path.string(),
              "); run `dnd crossval ", options.config_path, " --fold ", k, "` first");
    results.push_back(read_kitti_fold_result(path.string()));
  }
  const auto rows = aggregate_kitti_folds(results);
  const fs::path dir = base.kitti.crossval.run_dir;
  write_text_atomically((dir / "crossval.md").string(), crossval_markdown(rows, results));
  write_text_atomically((dir / "crossval.json").string(), crossval_json(rows, results));
  write_crossval_plot(results, dir.string());
  return {rows, results};
}

}  // namespace dnd::experiments
