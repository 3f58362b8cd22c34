#include <chrono>
#include <cstdio>
#include <memory>

#include "experiments/crossval.h"
#include "eval/kitti_eval.h"
#include "src/cli/commands.h"
#include "src/core/processes.h"

namespace dnd::cli {

Subcommand add_crossval_command(CLI::App& app, const int64_t& threads) {
  struct Options {
    ConfigArgs config;
    int64_t fold = -1, parallel = 0;
    bool aggregate = false, quiet = false;
  };
  auto options = std::make_shared<Options>();
  auto* command = app.add_subcommand(
      "crossval", "KITTI k-fold cross-validation: train and evaluate every fold, then aggregate (resumable)");
  add_config_args(command, options->config, true);
  command->add_option("--fold", options->fold, "run only this fold, in this process (e.g. one Slurm array task)");
  command->add_option("--parallel", options->parallel, "folds at once (default kitti.crossval.parallel)");
  command->add_flag("--aggregate", options->aggregate, "only aggregate the finished folds' results");
  command->add_flag("--quiet", options->quiet, "no progress display");
  return {command, [options, &threads] {
            experiments::CrossvalOptions crossval;
            crossval.config_path = options->config.file;
            crossval.overrides = options->config.overrides;
            crossval.parallel = options->parallel;
            crossval.threads = threads;
            crossval.quiet = options->quiet;
            crossval.executable = this_executable();
            const Config config = load(options->config);
            if (options->fold >= 0) {
              start_runtime(threads, config);
              experiments::run_crossval_fold(crossval, options->fold);
              return;
            }
            const auto t0 = std::chrono::steady_clock::now();
            const auto summary = experiments::run_crossval(crossval, options->aggregate);
            std::printf("%s\n%zu-fold cross-validation (%s), %.1f min; table, JSON and plot in %s/crossval.*\n",
                        eval::crossval_markdown(summary.rows, summary.folds).c_str(), summary.folds.size(),
                        config.kitti.data.folds.c_str(),
                        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / 60,
                        config.kitti.crossval.run_dir.c_str());
          }};
}

}  // namespace dnd::cli
