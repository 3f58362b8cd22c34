#include <algorithm>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "eval/evaluate.h"
#include "eval/periodic_eval.h"
#include "experiments/tasks.h"
#include "src/cli/commands.h"
#include "src/core/check.h"
#include "src/core/distributed.h"
#include "src/core/processes.h"
#include "src/core/runtime.h"

#ifndef DND_VERSION
#define DND_VERSION "unknown"
#endif

namespace dnd::cli {

Subcommand add_train_command(CLI::App& app, const int64_t& threads) {
  struct Options {
    ConfigArgs config;
    int64_t stop_after = 0, eval_trajectories = 0, nproc = 1;
    bool quiet = false;
  };
  auto options = std::make_shared<Options>();
  auto* command = app.add_subcommand("train", "train as the config says (resumes from the run folder)");
  add_config_args(command, options->config, true);
  command->add_option("--stop-after", options->stop_after,
                      "stop (with a checkpoint) after this many steps; rerun to continue");
  command->add_flag("--quiet", options->quiet, "no progress display");
  command->add_option("--eval-trajectories", options->eval_trajectories,
                      "disk task: sequences of the val split (test where there is none) evaluated at the end "
                      "(0 = all)");
  command->add_option("--nproc", options->nproc,
                      "data-parallel: start this many ranks on this machine (src/core/distributed.h); the "
                      "global batch is nproc x the config's")
      ->check(CLI::Range(1, 1024));
  return {command, [options, &threads] {
            const Config config = load(options->config);
            if (options->nproc > 1) {
              DND_CHECK(!distributed_environment().data_parallel(), "--nproc ", options->nproc,
                        ": WORLD_SIZE is set already (a launcher started this process); drop --nproc");
              // Each rank gets its share of the cores unless --threads or runtime.threads says otherwise.
              const int64_t cores = std::max<int64_t>(1, std::thread::hardware_concurrency());
              const int64_t per_rank = threads >= 0 ? threads
                                       : config.runtime.threads > 0 ? config.runtime.threads
                                                                    : std::max<int64_t>(1, cores / options->nproc);
              std::vector<std::string> args = {this_executable(), "train", options->config.file};
              args.insert(args.end(), options->config.overrides.begin(), options->config.overrides.end());
              args.insert(args.end(), {"--threads", std::to_string(per_rank), "--eval-trajectories",
                                       std::to_string(options->eval_trajectories)});
              if (options->stop_after > 0) args.insert(args.end(), {"--stop-after", std::to_string(options->stop_after)});
              if (options->quiet) args.push_back("--quiet");
              DND_CHECK(run_local_ranks(args, options->nproc), "--nproc ", options->nproc,
                        ": a rank failed (its error is above)");
              return;
            }
            start_runtime(threads, config);
            const bool rank0 = distributed_environment().rank == 0;
            if (rank0) {
              std::fprintf(stderr, "dnd %s | %s | run folder %s\n", DND_VERSION, runtime_report().c_str(),
                           config.train.run_dir.c_str());
            }
            const auto& spec = experiments::task_spec(config.task);
            const auto task = spec.make_training_task(config);
            if (rank0) std::fprintf(stderr, "%s\n", spec.describe_model(*task).c_str());
            const auto outcome =
                eval::train_with_evaluations(config, *task, spec.periodic_evaluation(config),
                                             spec.final_evaluation(config), options->stop_after, options->quiet);
            if (outcome.rank != 0) return;  // rank 0 reports
            if (!outcome.finished) {
              std::printf("stopped at step %lld of %lld; checkpoint %s (run the same command to continue)\n",
                          static_cast<long long>(outcome.steps_done), static_cast<long long>(config.train.steps),
                          outcome.checkpoint_path.c_str());
              return;
            }
            // The task's evaluation of the final checkpoint, on the validation data where there is some (the
            // disk val split, a KITTI fold's validation sequences): the test split is for `dnd table` and
            // `dnd eval`.
            eval::EvalRequest request;
            request.split = spec.final_split(config);
            request.max_trajectories = options->eval_trajectories;
            std::printf("trained %lld steps, final loss %.5f, checkpoint %s\n",
                        static_cast<long long>(outcome.steps_done), outcome.last_loss,
                        outcome.checkpoint_path.c_str());
            if (!request.split.empty()) std::printf("%s split:\n", request.split.c_str());
            std::printf("%s", spec.evaluate_report(outcome.checkpoint_path, request).c_str());
          }};
}

}  // namespace dnd::cli
