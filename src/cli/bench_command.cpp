#include <cstdio>
#include <fstream>
#include <memory>

#include <torch/csrc/autograd/profiler_legacy.h>

#include "experiments/benchmark.h"
#include "src/cli/commands.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/runtime.h"

namespace dnd::cli {

Subcommand add_bench_command(CLI::App& app, const int64_t& threads) {
  struct Options {
    ConfigArgs config;
    std::string what = "all", json, profile;
    double seconds = 2.0;
    bool untuned = false;
  };
  auto options = std::make_shared<Options>();
  auto* command = app.add_subcommand("bench", "time the U-Net, the K-step update, the filter and training steps");
  add_config_args(command, options->config, false);
  command->add_option("--what", options->what,
                      "all, filter (disk and kitti filters at batch 1, disk training steps), sensor (the disk image encoder and transformer alone), train_steps (disk training steps "
                      "alone), training (disk: stagewise against end-to-end epochs), peak (this machine's GEMM, depthwise "
                      "convolution and copy rates, which the disk rows' \"% of peak\" lines use), unet_forward_b1, "
                      "update_sample_b1 or train_step");
  command->add_option("--seconds", options->seconds, "measuring time per benchmark");
  command->add_option("--json", options->json, "also write the results as JSON to this file");
  command->add_option("--profile", options->profile,
                      "record every LibTorch op of the run into this file (Chrome trace JSON, chrome://tracing); "
                      "narrow the run with --what");
  command->add_flag("--untuned", options->untuned,
                    "skip the start-up tuning (threads, allocator): the 'before' baseline");
  return {command, [options, &threads] {
            const Config config = load(options->config);
            // Checked before the benchmark runs, not after it.
            if (!options->json.empty()) check_writable(options->json, "--json");
            if (!options->profile.empty()) check_writable(options->profile, "--profile");
            start_runtime(threads, config, !options->untuned);
            const std::string runtime =
                options->untuned ? "untuned (" + runtime_report() + ")" : runtime_report();
            std::vector<experiments::BenchResult> results;
            if (options->profile.empty()) {
              results = experiments::run_benchmarks(config, options->what, options->seconds);
            } else {
              std::ofstream trace(options->profile);
              DND_CHECK(trace.good(), "cannot write --profile '", options->profile, "' (is the folder writable?)");
              {
                torch::autograd::profiler::RecordProfile profile(trace);
                results = experiments::run_benchmarks(config, options->what, options->seconds);
              }
              trace.close();
              DND_CHECK(trace.good(), "writing --profile '", options->profile, "' failed (is the disk full?)");
            }
            std::printf("%s\n", runtime.c_str());
            for (const auto& r : results) {
              std::printf("%-36s median %9.3f ms  min %9.3f ms  (%lld calls)\n", r.name.c_str(), r.median_ms,
                          r.min_ms, static_cast<long long>(r.calls));
            }
            std::printf("%s", experiments::bench_summary(results).c_str());
            if (!options->json.empty()) {
              write_text_atomically(options->json, experiments::bench_json(results, runtime));
            }
          }};
}

}  // namespace dnd::cli
