// `dnd`: the command-line front end. Thin: parses arguments, sets up the process, calls library code.
#include <fmt/format.h>
#include <CLI/CLI.hpp>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>

#include "datasets/disk_generator.h"
#include "datasets/kitti_generator.h"
#include "eval/benchmark.h"
#include "eval/crossval.h"
#include "eval/kitti_eval.h"
#include "eval/periodic_eval.h"
#include "eval/disk_eval.h"
#include "eval/disk_table.h"
#include "eval/evaluate.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/core/processes.h"
#include "src/core/runtime.h"
#include "train/disk_task.h"
#include "train/kitti_task.h"
#include "train/toy_task.h"
#include "train/trainer.h"

#ifndef DND_VERSION
#define DND_VERSION "unknown"
#endif

namespace {

struct ConfigArgs {
  std::string file;
  std::vector<std::string> overrides;
};

void add_config_args(CLI::App* cmd, ConfigArgs& args, bool required) {
  auto* opt = cmd->add_option("config", args.file, "YAML config (e.g. configs/toy/default.yaml)");
  if (required) opt->required();
  cmd->add_option("overrides", args.overrides, "key.path=value overrides, e.g. train.steps=100");
}

dnd::Config load(ConfigArgs args) {
  // Where the config file is optional, `dnd bench key=value` means overrides of the built-in defaults.
  if (args.file.find('=') != std::string::npos && !std::filesystem::exists(args.file)) {
    args.overrides.insert(args.overrides.begin(), args.file);
    args.file.clear();
  }
  return args.file.empty() ? dnd::parse_config("{}", "built-in defaults", args.overrides)
                           : dnd::load_config(args.file, args.overrides);
}

void start_runtime(int64_t threads_flag, const dnd::Config& config, bool tuned = true) {
  if (!tuned) return;  // benchmark baseline: LibTorch's own defaults
  dnd::init_runtime({threads_flag >= 0 ? threads_flag : config.runtime.threads});
}

// Evaluates a KITTI checkpoint on its fold's held-out sequence: dead reckoning, the sensor alone and, after
// stage 1 or later, DnD. The sensor alone uses the stage-0 checkpoint this one descends from (followed
// through train.init_from; later stages retrain the CNN for the U-Net and leave its velocity head behind).
// Report files go to out_dir (default RUN_DIR/eval).
void evaluate_kitti_checkpoint(const std::string& checkpoint, bool use_raw, std::string out_dir) {
  const dnd::Config config = dnd::parse_config(dnd::load_checkpoint(checkpoint).config_yaml, checkpoint);
  if (out_dir.empty()) out_dir = (std::filesystem::path(checkpoint).parent_path().parent_path() / "eval").string();
  std::string sensor = checkpoint;
  for (dnd::Config c = config; c.train.stage != 0;) {
    if (c.train.init_from.empty() || !std::filesystem::exists(c.train.init_from)) {
      sensor.clear();  // no stage-0 ancestor: no sensor-alone row
      break;
    }
    sensor = c.train.init_from;
    c = dnd::parse_config(dnd::load_checkpoint(sensor).config_yaml, sensor);
  }
  if (!sensor.empty()) std::fprintf(stderr, "sensor alone: the velocity head of %s\n", sensor.c_str());
  std::vector<dnd::eval::LabelledCheckpoint> dnd_checkpoints;
  if (config.train.stage >= 1) dnd_checkpoints.push_back({dnd::eval::kitti_dnd_label(config), checkpoint});
  const auto result = dnd::eval::evaluate_kitti_fold(config, sensor, dnd_checkpoints, use_raw, out_dir);
  std::printf("%s(%s weights; report in %s)\n", dnd::eval::kitti_fold_markdown(result).c_str(),
              use_raw ? "raw" : "EMA", out_dir.c_str());
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"dnd: the DnD filter (differentiable filtering with a diffusion-model update step)"};
  app.set_version_flag("--version", std::string("dnd ") + DND_VERSION);
  app.require_subcommand(1);
  app.fallthrough();  // global options may follow the subcommand
  int64_t threads = -1;
  app.add_option("--threads", threads,
                 "intra-op threads (default: runtime.threads of the config; 0 = all cores)");

  // dnd config show
  auto* config_cmd = app.add_subcommand("config", "inspect configs");
  config_cmd->require_subcommand(1);
  ConfigArgs show_args;
  bool show_docs = false;
  auto* show_cmd =
      config_cmd->add_subcommand("show", "print the resolved config (extends and overrides applied)");
  add_config_args(show_cmd, show_args, true);
  show_cmd->add_flag("--docs", show_docs, "add a comment with each field's meaning");

  std::string eval_split = "test", eval_out;
  int64_t eval_max = 0;

  // dnd train
  ConfigArgs train_args;
  int64_t stop_after = 0;
  bool quiet = false;
  auto* train_cmd = app.add_subcommand("train", "train as the config says (resumes from the run folder)");
  add_config_args(train_cmd, train_args, true);
  train_cmd->add_option("--stop-after", stop_after,
                        "stop (with a checkpoint) after this many steps; rerun to continue");
  train_cmd->add_flag("--quiet", quiet, "no progress display");
  train_cmd->add_option("--eval-trajectories", eval_max,
                        "disk task: sequences of the val split (test where there is none) evaluated at the end (0 = all)");

  // dnd eval
  std::string checkpoint;
  bool use_raw = false;
  auto* eval_cmd = app.add_subcommand("eval", "evaluate a checkpoint, rebuilt from the checkpoint alone");
  std::vector<std::string> eval_overrides;
  eval_cmd->add_option("checkpoint", checkpoint, "checkpoint file (RUN_DIR/checkpoints/latest.pt)")
      ->required();
  eval_cmd->add_option("overrides", eval_overrides,
                       "disk task: key.path=value settings applied to the checkpoint's config, e.g. "
                       "diffusion.estimate_samples=8 (recorded in the report)");
  eval_cmd->add_flag("--raw", use_raw, "use the raw weights instead of the EMA weights");
  eval_cmd->add_option("--split", eval_split, "disk task: the split to evaluate (test, val or train)");
  eval_cmd->add_option("--max-trajectories", eval_max,
                       "disk task: evaluate only the first N sequences (0 = all)");
  eval_cmd->add_option("--out", eval_out, "disk task: report folder (default RUN_DIR/eval_SPLIT)");

  // dnd bench
  ConfigArgs bench_args;
  std::string bench_what = "all", bench_json_path;
  double bench_seconds = 2.0;
  bool untuned = false;
  auto* bench_cmd = app.add_subcommand("bench", "time the U-Net, the K-step update and a training step");
  add_config_args(bench_cmd, bench_args, false);
  bench_cmd->add_option("--what", bench_what,
                        "all, filter (disk), training (disk: stagewise against end-to-end epochs), unet_forward_b1, "
                        "update_sample_b1 or train_step");
  bench_cmd->add_option("--seconds", bench_seconds, "measuring time per benchmark");
  bench_cmd->add_option("--json", bench_json_path, "also write the results as JSON to this file");
  bench_cmd->add_flag("--untuned", untuned,
                      "skip the start-up tuning (threads, allocator): the 'before' baseline");

  // dnd generate-disks
  ConfigArgs gen_args;
  std::string gen_split = "all";
  bool gen_overwrite = false;
  int64_t gen_workers = 0;
  auto* gen_cmd =
      app.add_subcommand("generate-disks", "write the synthetic disk-tracking sequences into disk.data.dir");
  add_config_args(gen_cmd, gen_args, true);
  gen_cmd->add_option("--split", gen_split, "train, val, test or all (val only with validation_sequences > 0)")
      ->check(CLI::IsMember({"train", "val", "test", "all"}));
  gen_cmd->add_flag("--overwrite", gen_overwrite, "replace existing split folders");
  gen_cmd->add_option("--workers", gen_workers, "generator threads (0 = all cores)");

  // dnd crossval
  ConfigArgs cv_args;
  int64_t cv_fold = -1, cv_parallel = 0;
  bool cv_aggregate = false;
  auto* cv_cmd = app.add_subcommand(
      "crossval", "KITTI k-fold cross-validation: train and evaluate every fold, then aggregate (resumable)");
  add_config_args(cv_cmd, cv_args, true);
  cv_cmd->add_option("--fold", cv_fold, "run only this fold, in this process (e.g. one Slurm array task)");
  cv_cmd->add_option("--parallel", cv_parallel, "folds at once (default kitti.crossval.parallel)");
  cv_cmd->add_flag("--aggregate", cv_aggregate, "only aggregate the finished folds' results");
  cv_cmd->add_flag("--quiet", quiet, "no progress display");

  // dnd table
  std::string table_preset, table_run, table_rows;
  int64_t table_parallel = 0;
  auto* table_cmd = app.add_subcommand(
      "table", "every row of the paper's disk table: train what is missing, evaluate on test, write table.*");
  table_cmd->add_option("preset", table_preset, "table preset (e.g. configs/disk/table_cpu.yaml)")->required();
  table_cmd->add_option("--rows", table_rows, "comma-separated row names to produce (default: all)");
  table_cmd->add_option("--parallel", table_parallel, "runs trained at once, each its own process (default table.parallel)");
  table_cmd->add_option("--run", table_run, "train only this run, in this process (e.g. one cluster job)");
  table_cmd->add_flag("--quiet", quiet, "no progress display");

  // dnd generate-kitti
  ConfigArgs kgen_args;
  bool kgen_overwrite = false;
  int64_t kgen_workers = 0;
  auto* kgen_cmd = app.add_subcommand(
      "generate-kitti", "write synthetic sequences in the raw KITTI odometry layout into kitti.data.dir");
  add_config_args(kgen_cmd, kgen_args, true);
  kgen_cmd->add_flag("--overwrite", kgen_overwrite, "replace existing sequences/ and poses/ folders");
  kgen_cmd->add_option("--workers", kgen_workers, "generator threads (0 = all cores)");

  CLI11_PARSE(app, argc, argv);

  try {
    if (*show_cmd) {
      std::cout << dnd::to_yaml(load(show_args), show_docs);
    } else if (*train_cmd) {
      const dnd::Config config = load(train_args);
      start_runtime(threads, config);
      std::fprintf(stderr, "dnd %s | %s | run folder %s\n", DND_VERSION, dnd::runtime_report().c_str(),
                   config.train.run_dir.c_str());
      std::unique_ptr<dnd::train::TrainingTask> task;
      if (config.task == "disk") {
        task = std::make_unique<dnd::train::DiskTask>(config);
      } else if (config.task == "kitti") {
        auto kitti = std::make_unique<dnd::train::KittiTask>(config);
        std::fprintf(stderr, "%s\n", dnd::models::kitti_parameter_report(
                                         dynamic_cast<dnd::models::DndKittiImpl&>(kitti->model())).c_str());
        task = std::move(kitti);
      } else {
        task = std::make_unique<dnd::train::ToyTask>(config);
      }
      const auto outcome = dnd::train::run_training(config, *task, stop_after, quiet,
                                                      dnd::eval::make_periodic_evaluation(config));
      if (!outcome.finished) {
        std::printf("stopped at step %lld of %lld; checkpoint %s (run the same command to continue)\n",
                    static_cast<long long>(outcome.steps_done), static_cast<long long>(config.train.steps),
                    outcome.checkpoint_path.c_str());
      } else if (config.task == "kitti") {
        std::printf("trained %lld steps, final loss %.5f, checkpoint %s\n",
                    static_cast<long long>(outcome.steps_done), outcome.last_loss,
                    outcome.checkpoint_path.c_str());
        evaluate_kitti_checkpoint(outcome.checkpoint_path, false, "");
      } else if (config.task == "disk") {
        // The validation table where the data has a val split: the test split is for `dnd table` / `dnd eval`.
        const auto split = dnd::eval::disk_watch_split(config);
        std::printf("trained %lld steps, final loss %.5f, checkpoint %s; %s split:\n",
                    static_cast<long long>(outcome.steps_done), outcome.last_loss,
                    outcome.checkpoint_path.c_str(), split.c_str());
        const auto e =
            dnd::eval::evaluate_disk_checkpoint(outcome.checkpoint_path, false, split, eval_max, "");
        std::printf("%s", dnd::eval::disk_table_markdown(e).c_str());
      } else {
        std::printf("trained %lld steps, final loss %.5f, checkpoint %s\nevaluation (EMA weights):\n%s",
                    static_cast<long long>(outcome.steps_done), outcome.last_loss,
                    outcome.checkpoint_path.c_str(), dnd::eval::format_table(outcome.evaluation).c_str());
      }
    } else if (*gen_cmd) {
      // A table preset stands for the config of its data (table.data).
      if (dnd::eval::is_table_preset(gen_args.file)) gen_args.file = dnd::eval::load_table_preset(gen_args.file).data_config;
      const dnd::Config config = load(gen_args);
      const auto& g = config.disk.generator;
      for (const std::string split : {"train", "val", "test"}) {
        if (gen_split != "all" && gen_split != split) continue;
        const int64_t count = split == "train" ? g.train_sequences
                              : split == "val" ? g.validation_sequences
                                               : g.test_sequences;
        if (split == "val" && count == 0) {
          if (gen_split == "val") throw dnd::Error("--split val: disk.generator.validation_sequences is 0");
          continue;
        }
        const auto s = dnd::datasets::generate_disk_split(g, config.seed, config.disk.data.dir, split, count,
                                                          gen_workers, gen_overwrite);
        std::printf("%s/%s: %lld sequences x %lld frames, occluded frames %.1f %%, %.1f MB, %.1f s\n",
                    config.disk.data.dir.c_str(), split.c_str(), static_cast<long long>(s.sequences),
                    static_cast<long long>(g.frames), 100.0 * s.occluded_fraction(), s.bytes / 1e6,
                    s.seconds);
      }
    } else if (*table_cmd) {
      const auto preset = dnd::eval::load_table_preset(table_preset);
      if (!table_run.empty()) {
        const auto config = dnd::eval::table_run_config(preset, preset.run(table_run));
        start_runtime(threads, config);
        dnd::eval::train_table_run(preset, table_run, quiet);
      } else {
        dnd::init_runtime({threads >= 0 ? threads : 0});
        dnd::eval::TableOptions options;
        for (size_t start = 0; start < table_rows.size();) {
          const size_t end = std::min(table_rows.find(',', start), table_rows.size());
          if (end > start) options.rows.push_back(table_rows.substr(start, end - start));
          start = end + 1;
        }
        options.parallel = table_parallel;
        options.threads = threads;
        options.quiet = quiet;
        const auto rows = dnd::eval::run_table(preset, options);
        std::printf("%s\ntable, JSON, CSV and bar chart in %s/table.*\n", dnd::eval::table_markdown(preset, rows).c_str(),
                    preset.run_dir.c_str());
      }
    } else if (*kgen_cmd) {
      const dnd::Config config = load(kgen_args);
      const auto s = dnd::datasets::generate_kitti(config.kitti.generator, config.seed, config.kitti.data.dir,
                                                   kgen_workers, kgen_overwrite);
      std::printf("%s: %lld sequences, %lld frames (x 2 cameras), %.1f MB, %.1f s\n",
                  config.kitti.data.dir.c_str(), static_cast<long long>(s.sequences),
                  static_cast<long long>(s.frames), s.bytes / 1e6, s.seconds);
    } else if (*eval_cmd) {
      dnd::init_runtime({threads >= 0 ? threads : 0});
      const auto task = dnd::parse_config(dnd::load_checkpoint(checkpoint).config_yaml, checkpoint).task;
      if (task != "disk" && !eval_overrides.empty()) {
        throw dnd::Error("dnd eval: config overrides are supported for disk checkpoints only; '" + checkpoint +
                         "' is of task '" + task + "'");
      }
      if (task == "kitti") {
        evaluate_kitti_checkpoint(checkpoint, use_raw, eval_out);
      } else if (task == "disk") {
        const auto e =
            dnd::eval::evaluate_disk_checkpoint(checkpoint, use_raw, eval_split, eval_max, eval_out,
                                                           eval_overrides);
        std::printf("%s", dnd::eval::disk_table_markdown(e).c_str());
      } else {
        const auto e = dnd::eval::evaluate_checkpoint(checkpoint, use_raw);
        std::printf("%s (step %lld, %s weights)\n%s", e.checkpoint.c_str(), static_cast<long long>(e.step),
                    e.weights.c_str(), dnd::eval::format_table(e.rows).c_str());
      }
    } else if (*cv_cmd) {
      dnd::eval::CrossvalOptions options;
      options.config_path = cv_args.file;
      options.overrides = cv_args.overrides;
      options.parallel = cv_parallel;
      options.threads = threads;
      options.quiet = quiet;
      options.executable = dnd::this_executable();
      const dnd::Config config = load(cv_args);
      if (cv_fold >= 0) {
        start_runtime(threads, config);
        dnd::eval::run_crossval_fold(options, cv_fold);
      } else {
        const auto t0 = std::chrono::steady_clock::now();
        const auto summary = dnd::eval::run_crossval(options, cv_aggregate);
        const int64_t n = static_cast<int64_t>(summary.folds.size());
        std::printf("%s\n%lld-fold cross-validation (%s), %.1f min; table, JSON and plot in %s/crossval.*\n",
                    dnd::eval::crossval_markdown(summary.rows, summary.folds).c_str(), static_cast<long long>(n),
                    config.kitti.data.folds.c_str(),
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / 60,
                    config.kitti.crossval.run_dir.c_str());
      }
    } else if (*bench_cmd) {
      const dnd::Config config = load(bench_args);
      start_runtime(threads, config, !untuned);
      const std::string runtime = untuned ? "untuned (" + dnd::runtime_report() + ")" : dnd::runtime_report();
      const auto results = dnd::eval::run_benchmarks(config, bench_what, bench_seconds);
      std::printf("%s\n", runtime.c_str());
      for (const auto& r : results) {
        std::printf("%-18s median %9.3f ms  min %9.3f ms  (%lld calls)\n", r.name.c_str(), r.median_ms,
                    r.min_ms, static_cast<long long>(r.calls));
      }
      const auto find = [&](const std::string& name) {
        for (const auto& r : results) {
          if (r.name == name) return r.median_ms;
        }
        return 0.0;
      };
      if (find("train_epoch_teacher_forcing") > 0) {
        std::printf("end-to-end (BPTT over whole trajectories) / stagewise (teacher forcing) epoch time: %.1fx\n",
                    find("train_epoch_bptt_whole_trajectory") / find("train_epoch_teacher_forcing"));
      }
      if (!bench_json_path.empty()) {
        std::ofstream(bench_json_path) << dnd::eval::bench_json(results, runtime);
      }
    }
  } catch (const dnd::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 2;
  } catch (const c10::Error& e) {
    std::fprintf(stderr, "error (libtorch): %s\n", e.what_without_backtrace());
    return 3;
  }
  return 0;
}
