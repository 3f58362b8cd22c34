#include <cstdio>
#include <fstream>
#include <memory>

#include "eval/benchmark.h"
#include "src/cli/commands.h"
#include "src/core/check.h"
#include "src/core/runtime.h"

namespace dnd::cli {

Subcommand add_bench_command(CLI::App& app, const int64_t& threads) {
  struct Options {
    ConfigArgs config;
    std::string what = "all", json;
    double seconds = 2.0;
    bool untuned = false;
  };
  auto options = std::make_shared<Options>();
  auto* command = app.add_subcommand("bench", "time the U-Net, the K-step update, the filter and training steps");
  add_config_args(command, options->config, false);
  command->add_option("--what", options->what,
                      "all, filter (disk and kitti filters at batch 1), training (disk: stagewise against end-to-end epochs), unet_forward_b1, "
                      "update_sample_b1 or train_step");
  command->add_option("--seconds", options->seconds, "measuring time per benchmark");
  command->add_option("--json", options->json, "also write the results as JSON to this file");
  command->add_flag("--untuned", options->untuned,
                    "skip the start-up tuning (threads, allocator): the 'before' baseline");
  return {command, [options, &threads] {
            const Config config = load(options->config);
            start_runtime(threads, config, !options->untuned);
            const std::string runtime =
                options->untuned ? "untuned (" + runtime_report() + ")" : runtime_report();
            const auto results = eval::run_benchmarks(config, options->what, options->seconds);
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
            // Steps per second of every filter step, and its speed-up over the reference's way measured here.
            double reference = 0;
            for (const auto& r : results) {
              if (r.name.rfind("reference_step_b1", 0) == 0) reference = r.median_ms;
            }
            for (const auto& r : results) {
              const bool step = r.name.find("filter_step_b1") != std::string::npos ||
                                r.name.find("filter_pipelined_b1") != std::string::npos;
              if (!step || r.median_ms <= 0) continue;
              std::printf("%-32s %8.1f steps/s", r.name.c_str(), 1000.0 / r.median_ms);
              if (reference > 0) std::printf("  (%.1fx the reference's way of stepping)", reference / r.median_ms);
              std::printf("\n");
            }
            if (find("train_epoch_teacher_forcing") > 0) {
              std::printf("end-to-end (BPTT over whole trajectories) / stagewise (teacher forcing) epoch time: %.1fx\n",
                          find("train_epoch_bptt_whole_trajectory") / find("train_epoch_teacher_forcing"));
            }
            if (!options->json.empty()) {
              std::ofstream out(options->json);
              out << eval::bench_json(results, runtime);
              out.close();
              DND_CHECK(out.good(), "cannot write --json '", options->json, "' (is the folder writable?)");
            }
          }};
}

}  // namespace dnd::cli
