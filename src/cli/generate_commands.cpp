#include <cstdio>
#include <memory>

#include "datasets/disk_generator.h"
#include "datasets/kitti_generator.h"
#include "experiments/disk_table.h"
#include "src/cli/commands.h"
#include "src/core/check.h"

namespace dnd::cli {
namespace {

// The config of CONFIG, or of a table preset's data (table.data, with the preset's table.set applied).
Config load_data_config(ConfigArgs args) {
  if (experiments::is_table_preset(args.file)) {
    const auto preset = experiments::load_table_preset(args.file);
    args.file = preset.data_config;
    args.overrides.insert(args.overrides.begin(), preset.overrides.begin(), preset.overrides.end());
  }
  return load(args);
}

}  // namespace

Subcommand add_generate_disks_command(CLI::App& app) {
  struct Options {
    ConfigArgs config;
    std::string split = "all";
    bool overwrite = false;
    int64_t workers = 0;
  };
  auto options = std::make_shared<Options>();
  auto* command =
      app.add_subcommand("generate-disks", "write the synthetic disk-tracking sequences into disk.data.dir");
  add_config_args(command, options->config, true);
  command
      ->add_option("--split", options->split,
                   "train, val, test or all (val only with validation_sequences > 0)")
      ->check(CLI::IsMember({"train", "val", "test", "all"}));
  command->add_flag("--overwrite", options->overwrite, "replace existing split folders");
  command->add_option("--workers", options->workers, "generator threads (0 = all cores)");
  return {command, [options] {
            const Config config = load_data_config(options->config);
            const auto& g = config.disk.generator;
            for (const auto& [split, s] :
                 datasets::generate_disk_splits(g, config.seed, config.disk.data.dir, options->split,
                                                options->workers, options->overwrite)) {
              std::printf("%s/%s: %lld sequences x %lld frames, occluded frames %.1f %%, %.1f MB, %.1f s\n",
                          config.disk.data.dir.c_str(), split.c_str(), static_cast<long long>(s.sequences),
                          static_cast<long long>(g.frames), 100.0 * s.occluded_fraction(), s.bytes / 1e6,
                          s.seconds);
            }
          }};
}

Subcommand add_generate_kitti_command(CLI::App& app) {
  struct Options {
    ConfigArgs config;
    bool overwrite = false;
    int64_t workers = 0;
  };
  auto options = std::make_shared<Options>();
  auto* command = app.add_subcommand(
      "generate-kitti", "write synthetic sequences in the raw KITTI odometry layout into kitti.data.dir");
  add_config_args(command, options->config, true);
  command->add_flag("--overwrite", options->overwrite, "replace existing sequences/ and poses/ folders");
  command->add_option("--workers", options->workers, "generator threads (0 = all cores)");
  return {command, [options] {
            const Config config = load_data_config(options->config);
            const auto s =
                datasets::generate_kitti(config.kitti.generator, config.seed, config.kitti.data.dir,
                                         options->workers, options->overwrite);
            std::printf("%s: %lld sequences, %lld frames (x 2 cameras), %.1f MB, %.1f s\n",
                        config.kitti.data.dir.c_str(), static_cast<long long>(s.sequences),
                        static_cast<long long>(s.frames), s.bytes / 1e6, s.seconds);
          }};
}

}  // namespace dnd::cli
