// The subcommands of `dnd`, one file each. Every add_*_command registers its options on `app` and returns
// the subcommand with the action main() runs when it was selected. `threads` is the global --threads flag
// (-1 = the config's runtime.threads), read when the action runs.
#pragma once

#include <CLI/CLI.hpp>

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "src/core/config.h"

namespace dnd::cli {

struct Subcommand {
  CLI::App* app = nullptr;
  std::function<void()> run;
};

// A config file with key.path=value overrides, as most subcommands take them.
struct ConfigArgs {
  std::string file;
  std::vector<std::string> overrides;
};
void add_config_args(CLI::App* command, ConfigArgs& args, bool required);
// The resolved config; without a file (allowed where `required` was false), the built-in defaults.
Config load(ConfigArgs args);
// Threads and allocator set-up of the process (src/core/runtime.h); `tuned` false keeps LibTorch's defaults.
void start_runtime(int64_t threads_flag, const Config& config, bool tuned = true);

Subcommand add_config_command(CLI::App& app);
Subcommand add_train_command(CLI::App& app, const int64_t& threads);
Subcommand add_eval_command(CLI::App& app, const int64_t& threads);
Subcommand add_generate_disks_command(CLI::App& app);
Subcommand add_generate_kitti_command(CLI::App& app);
Subcommand add_table_command(CLI::App& app, const int64_t& threads);
Subcommand add_crossval_command(CLI::App& app, const int64_t& threads);
Subcommand add_bench_command(CLI::App& app, const int64_t& threads);
Subcommand add_import_command(CLI::App& app);

}  // namespace dnd::cli
