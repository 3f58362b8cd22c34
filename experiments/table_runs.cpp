#include "experiments/table_runs.h"

#include <ATen/Parallel.h>
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <thread>

#include "experiments/tasks.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/processes.h"
#include "train/trainer.h"

namespace dnd::experiments {
namespace {

namespace fs = std::filesystem;

double read_seconds(const fs::path& path) {
  std::ifstream in(path);
  double s = 0;
  return (in >> s) ? s : -1;
}

}  // namespace

std::string TableJob::name() const { return fold < 0 ? run : fmt::format("{}/fold_{}", run, fold); }

bool table_job_finished(const TablePreset& preset, const TableJob& job) {
  const auto config = table_run_config(preset, preset.run(job.run), job.fold);
  const auto path = train::latest_checkpoint_path(config.train.run_dir);
  return fs::exists(path) && load_checkpoint(path).step >= config.train.steps;
}

void train_table_job(const TablePreset& preset, const TableJob& job, bool quiet) {
  const auto& run = preset.run(job.run);
  if (!run.after.empty()) {
    DND_CHECK(table_job_finished(preset, {run.after, job.fold}), "table: run '", job.name(), "' starts from '",
              TableJob{run.after, job.fold}.name(), "', which has not finished");
  }
  const auto config = table_run_config(preset, run, job.fold);
  const auto t0 = std::chrono::steady_clock::now();
  const auto outcome = train_config(config, 0, quiet);
  DND_CHECK(outcome.finished, "table: run '", job.name(), "' did not finish");
  const fs::path seconds_file = fs::path(config.train.run_dir) / "train_seconds.txt";
  const double before = std::max(0.0, read_seconds(seconds_file));
  std::ofstream(seconds_file) << fmt::format(
      "{:.1f}\n", before + std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
}

std::vector<std::string> needed_runs(const TablePreset& preset, const std::vector<TableRowSpec>& rows) {
  std::vector<std::string> order;
  std::set<std::string> seen;
  for (const auto& row : rows) {
    std::vector<std::string> chain;
    for (std::string r = row.run; !r.empty(); r = preset.run(r).after) chain.push_back(r);
    for (auto it = chain.rbegin(); it != chain.rend(); ++it) {
      if (seen.insert(*it).second) order.push_back(*it);
    }
  }
  return order;
}

std::vector<TableRowSpec> select_rows(const TablePreset& preset, const std::vector<std::string>& names) {
  std::vector<TableRowSpec> rows;
  for (const auto& row : preset.rows) {
    if (names.empty() || std::find(names.begin(), names.end(), row.name) != names.end()) rows.push_back(row);
  }
  for (const auto& wanted : names) {
    DND_CHECK(std::any_of(rows.begin(), rows.end(), [&](const TableRowSpec& r) { return r.name == wanted; }),
              preset.path, ": no row named '", wanted, "'");
  }
  return rows;
}

double table_chain_seconds(const TablePreset& preset, const std::string& run, int64_t fold) {
  double total = 0;
  for (std::string r = run; !r.empty(); r = preset.run(r).after) {
    const double s = read_seconds(table_run_folder(preset, r, fold) / "train_seconds.txt");
    if (s < 0) return -1;
    total += s;
  }
  return total;
}

void train_table_jobs(const TablePreset& preset, const std::vector<std::string>& runs,
                      const std::vector<int64_t>& folds, const TableTrainingOptions& options) {
  std::vector<TableJob> todo;  // fold-major, every run after the one it starts from (needed_runs' order)
  for (const int64_t fold : folds) {
    for (const auto& r : runs) {
      if (!table_job_finished(preset, {r, fold})) todo.push_back({r, fold});
    }
  }
  const int64_t parallel = options.parallel > 0 ? options.parallel : preset.parallel;
  const int64_t cores = std::max<int64_t>(1, std::thread::hardware_concurrency());
  const int64_t threads = options.threads >= 0 ? options.threads : std::max<int64_t>(1, cores / parallel);
  std::fprintf(stderr, "table %s: %zu run(s) to train, %lld at a time; logs in %s/runs/NAME/log.txt\n",
               preset.name.c_str(), todo.size(), static_cast<long long>(parallel), preset.run_dir.c_str());
  std::set<std::string> unfinished;
  for (const auto& j : todo) unfinished.insert(j.name());
  const auto waiting = [&](const TableJob& j) {
    const auto& after = preset.run(j.run).after;
    return !after.empty() && unfinished.count(TableJob{after, j.fold}.name()) > 0;
  };
  if (parallel <= 1) {
    const int64_t caller_threads = at::get_num_threads();  // each run sets its own; restored below
    for (const auto& j : todo) {
      std::fprintf(stderr, "table: training run '%s'\n", j.name().c_str());
      const int64_t run_threads = table_run_config(preset, preset.run(j.run), j.fold).runtime.threads;
      at::set_num_threads(options.threads >= 0 ? std::max<int64_t>(1, options.threads)
                                               : (run_threads > 0 ? run_threads : cores));
      train_table_job(preset, j, options.quiet);
    }
    at::set_num_threads(caller_threads);
    return;
  }
  ProcessPool pool;
  std::vector<std::string> failed;
  std::set<std::string> started;
  while (true) {
    for (size_t i = 0; i < todo.size() && static_cast<int64_t>(pool.running()) < parallel; ++i) {
      const auto& j = todo[i];
      if (started.count(j.name()) || waiting(j)) continue;
      std::fprintf(stderr, "table: training run '%s'\n", j.name().c_str());
      std::vector<std::string> args{this_executable(), "table", preset.path, "--run", j.run,
                                    "--threads", std::to_string(threads), "--quiet"};
      if (j.fold >= 0) args.insert(args.end(), {"--fold", std::to_string(j.fold)});
      pool.start({args, (table_run_folder(preset, j.run, j.fold) / "log.txt").string()}, static_cast<int64_t>(i));
      started.insert(j.name());
    }
    if (pool.running() == 0) break;
    const auto ended = pool.wait_one();
    const auto& j = todo[static_cast<size_t>(ended.id)];
    std::fprintf(stderr, "table: run '%s' %s (%.1f min)\n", j.name().c_str(), ended.ok ? "finished" : "FAILED",
                 ended.seconds / 60);
    if (ended.ok) {
      unfinished.erase(j.name());
    } else {
      failed.push_back((table_run_folder(preset, j.run, j.fold) / "log.txt").string());
    }
  }
  DND_CHECK(failed.empty(), "table: ", failed.size(), " run(s) failed; see ", failed.front(),
            " and rerun the same command (finished runs are kept)");
  DND_CHECK(unfinished.empty(), "table: ", unfinished.size(), " run(s) could not start: the runs they start "
            "from failed");
}

}  // namespace dnd::experiments
