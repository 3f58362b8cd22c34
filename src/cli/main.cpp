// `dnd`: the command-line front end. Parses arguments and runs the selected subcommand (one file each,
// src/cli/*_command.cpp), which calls library code. Every exception ends here as an error message and a
// non-zero exit status; none reaches std::terminate.
#include <c10/util/Exception.h>

#include <cstdio>
#include <exception>
#include <new>
#include <vector>

#include "src/cli/commands.h"
#include "src/core/check.h"
#include "src/core/processes.h"

#ifndef DND_VERSION
#define DND_VERSION "unknown"
#endif

int main(int argc, char** argv) {
  dnd::this_executable();  // resolved now, before a rebuild can replace the file (src/core/processes.h)
  CLI::App app{"dnd: the DnD filter (differentiable filtering with a diffusion-model update step)"};
  app.set_version_flag("--version", std::string("dnd ") + DND_VERSION);
  app.require_subcommand(1);
  app.fallthrough();  // global options may follow the subcommand
  int64_t threads = -1;
  app.add_option("--threads", threads, "intra-op threads (default: runtime.threads of the config; 0 = all cores)");
  using namespace dnd::cli;
  const std::vector<Subcommand> commands = {
      add_config_command(app),          add_train_command(app, threads),    add_eval_command(app, threads),
      add_generate_disks_command(app),  add_generate_kitti_command(app),    add_table_command(app, threads),
      add_crossval_command(app, threads), add_bench_command(app, threads), add_import_command(app)};
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    for (const auto& command : commands) {
      if (command.app->parsed()) command.run();
    }
  } catch (const dnd::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 2;
  } catch (const c10::Error& e) {
    std::fprintf(stderr, "error (libtorch): %s\n", e.what_without_backtrace());
    return 3;
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "error: out of memory (a smaller batch, model or input may fit)\n");
    return 4;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 4;
  } catch (...) {
    std::fprintf(stderr, "error: an unknown exception ended the command\n");
    return 5;
  }
  return 0;
}
