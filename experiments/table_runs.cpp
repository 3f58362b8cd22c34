#include "experiments/table_runs.h"

#include <ATen/Parallel.h>
#include <fmt/format.h>
#include <fmt/ranges.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <thread>

#include "experiments/stale_runs.h"
#include "experiments/tasks.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/processes.h"
#include "src/core/progress.h"
#include "src/core/slug.h"
#include "train/trainer.h"

namespace dnd::experiments {
namespace {

namespace fs = std::filesystem;

double read_seconds(const fs::path& path) {
  std::ifstream in(path);
  double s = 0;
  return (in >> s) ? s : -1;
}

int64_t first_seed(const TablePreset& preset) { return preset.run_seeds().front(); }

// A final job that is its run's chosen grid point: the first seed's, where grid points train the full budget.
bool is_grid_point_alias(const TablePreset& preset, const TableJob& job) {
  return job.grid_point < 0 && !preset.run(job.run).grid.empty() && preset.run_grid_fraction(job.run) == 1 &&
         job.seed == first_seed(preset);
}

fs::path with_fold(const fs::path& folder, int64_t fold) {
  return fold < 0 ? folder : folder / fmt::format("fold_{}", fold);
}

fs::path run_folder(const TablePreset& preset, const std::string& run) {
  return fs::path(preset.run_dir) / "runs" / run;
}

fs::path choice_path(const TablePreset& preset, const std::string& run, int64_t fold) {
  return run_folder(preset, run) / (fold < 0 ? std::string("choice.json") : fmt::format("choice_fold_{}.json", fold));
}

// What a row's evaluation of a final job is made from (table_runs.h, record_row_evaluation).
nlohmann::json row_evaluation_key(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold) {
  return {{"row", row.name},
          {"filter", row.filter},
          {"eval_overrides", row.eval_overrides},
          {"belief_samples", preset.belief_samples},
          {"eval_trajectories", preset.eval_trajectories},
          {"job_config", to_yaml(table_job_config(preset, table_final_job(row.run, seed, fold)))}};
}

fs::path row_evaluation_path(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold) {
  return table_row_folder(preset, row, seed, fold) / "table_evaluation.json";
}

// A grid point's validation score as cached in its folder's val_score.json for its checkpoint's step;
// nullopt where none is (or an unreadable one, scored again).
std::optional<double> cached_val_score(const TablePreset& preset, const TableJob& job) {
  const auto cache = table_job_folder(preset, job) / "val_score.json";
  if (!fs::exists(cache)) return std::nullopt;
  const auto checkpoint = train::latest_checkpoint_path(table_job_config(preset, job).train.run_dir);
  try {
    std::ifstream in(cache);
    const auto j = nlohmann::json::parse(in);
    if (j.at("step").get<int64_t>() == load_checkpoint(checkpoint).step) return j.at("score").get<double>();
  } catch (const std::exception&) {
  }
  return std::nullopt;
}

// Scores a finished grid point on validation and caches the score in its val_score.json.
double score_grid_point(const TablePreset& preset, const TableJob& job, const ValScore& score) {
  const auto folder = table_job_folder(preset, job);
  const auto config = table_job_config(preset, job);
  const auto checkpoint = train::latest_checkpoint_path(config.train.run_dir);
  const int64_t step = load_checkpoint(checkpoint).step;
  std::fprintf(stderr, "table: scoring grid point '%s' on validation\n", job.name().c_str());
  const double value = score(config, checkpoint, (folder / "eval_val").string());
  write_file_atomically((folder / "val_score.json").string(), [&](std::ostream& out) {
    out << nlohmann::json{{"score", value}, {"step", step}, {"checkpoint", checkpoint}}.dump(2) << "\n";
  });
  return value;
}

// The task's validation score of a grid point (experiments/tasks.h).
ValScore task_val_score(const TablePreset& preset) {
  return [&preset](const Config& config, const std::string& checkpoint, const std::string& out_dir) {
    const auto& task = task_spec(preset.task);
    DND_CHECK(task.table_val_score, preset.path, ": task ", preset.task, " has no validation score for grids");
    return task.table_val_score(preset, config, checkpoint, out_dir);
  };
}

// Scores every finished point of the run's grid on validation that has no cached score (score_grid_point)
// and records the lowest in choice[_fold_K].json.
GridChoice make_grid_choice(const TablePreset& preset, const std::string& run_name, int64_t fold,
                            const ValScore& score) {
  const auto& run = preset.run(run_name);
  GridChoice choice{run.grid, {}, -1};
  for (int64_t g = 0; g < static_cast<int64_t>(run.grid.size()); ++g) {
    const TableJob job{run_name, fold, g, -1};
    const auto cached = cached_val_score(preset, job);
    choice.scores.push_back(cached ? *cached : score_grid_point(preset, job, score));
  }
  choice.chosen = lowest_score(choice.scores, preset.path + " runs." + run_name + " grid");
  write_file_atomically(choice_path(preset, run_name, fold).string(), [&](std::ostream& out) {
    out << nlohmann::json{{"grid", choice.grid},
                          {"val_scores", choice.scores},
                          {"chosen", choice.chosen},
                          {"grid_fraction", preset.run_grid_fraction(run_name)},
                          {"split", "val"}}
               .dump(2)
        << "\n";
  });
  std::fprintf(stderr, "table: run '%s'%s chooses grid point %lld (val %.4f)\n", run_name.c_str(),
               fold < 0 ? "" : fmt::format(" fold {}", fold).c_str(), static_cast<long long>(choice.chosen),
               choice.scores[static_cast<size_t>(choice.chosen)]);
  return choice;
}

}  // namespace

std::string TableJob::name() const {
  std::string out = run;
  if (grid_point >= 0) out += fmt::format("/grid_{}", grid_point);
  if (grid_point < 0 && seed >= 0) out += fmt::format("/seed_{}", seed);
  if (fold >= 0) out += fmt::format("/fold_{}", fold);
  return out;
}

std::vector<TableJob> table_run_jobs(const TablePreset& preset, const std::string& run, int64_t fold) {
  std::vector<TableJob> jobs;
  for (int64_t g = 0; g < static_cast<int64_t>(preset.run(run).grid.size()); ++g) jobs.push_back({run, fold, g, -1});
  for (const int64_t seed : preset.run_seeds()) jobs.push_back(table_final_job(run, seed, fold));
  return jobs;
}

TableJob table_final_job(const std::string& run, int64_t seed, int64_t fold) { return {run, fold, -1, seed}; }

int64_t lowest_score(const std::vector<double>& scores, const std::string& where) {
  int64_t best = -1;
  for (size_t i = 0; i < scores.size(); ++i) {
    if (std::isfinite(scores[i]) && (best < 0 || scores[i] < scores[static_cast<size_t>(best)]))
      best = static_cast<int64_t>(i);
  }
  DND_CHECK(best >= 0, where, ": no grid point has a finite validation score");
  return best;
}

std::optional<GridChoice> recorded_grid_choice(const TablePreset& preset, const std::string& run, int64_t fold) {
  const auto& grid = preset.run(run).grid;
  const auto path = choice_path(preset, run, fold);
  if (grid.empty() || !fs::exists(path)) return std::nullopt;
  try {
    std::ifstream in(path);
    const auto j = nlohmann::json::parse(in);
    GridChoice c{j.at("grid").get<std::vector<std::vector<std::string>>>(), j.at("val_scores").get<std::vector<double>>(),
                 j.at("chosen").get<int64_t>()};
    // A choice made for another grid, or for its points at another fraction of the steps, is no choice for
    // this one: the grid is searched again.
    if (c.grid != grid || j.at("grid_fraction").get<double>() != preset.run_grid_fraction(run) || c.chosen < 0 ||
        c.chosen >= static_cast<int64_t>(grid.size()))
      return std::nullopt;
    return c;
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

fs::path table_job_folder(const TablePreset& preset, const TableJob& job) {
  const auto folder = run_folder(preset, job.run);
  if (job.grid_point >= 0) return with_fold(folder / fmt::format("grid_{}", job.grid_point), job.fold);
  if (is_grid_point_alias(preset, job)) {
    const auto choice = recorded_grid_choice(preset, job.run, job.fold);
    DND_CHECK(choice, "table: run '", job.name(), "' is its grid's chosen point, and no choice is recorded yet (",
              choice_path(preset, job.run, job.fold).string(), ")");
    return with_fold(folder / fmt::format("grid_{}", choice->chosen), job.fold);
  }
  return with_fold(job.seed >= 0 ? folder / fmt::format("seed_{}", job.seed) : folder, job.fold);
}

Config table_job_config(const TablePreset& preset, const TableJob& job) {
  const auto& run = preset.run(job.run);
  int64_t point = job.grid_point;
  if (point < 0 && !run.grid.empty()) {
    const auto choice = recorded_grid_choice(preset, job.run, job.fold);
    DND_CHECK(choice, "table: run '", job.name(), "' trains at its grid's chosen point, and no choice is recorded "
              "yet (", choice_path(preset, job.run, job.fold).string(), ")");
    point = choice->chosen;
  }
  auto overrides = table_run_overrides(preset, run, point, job.fold);
  const int64_t seed = job.grid_point >= 0 ? first_seed(preset) : job.seed;
  if (seed >= 0) overrides.push_back("seed=" + std::to_string(seed));
  if (!run.after.empty()) {
    const auto from = table_final_job(run.after, seed, job.fold);
    overrides.push_back("train.init_from=" + train::latest_checkpoint_path(table_job_folder(preset, from).string()));
  }
  const double fraction = preset.run_grid_fraction(job.run);
  if (job.grid_point >= 0 && fraction < 1) {
    const int64_t steps = table_run_config_with(preset, run, overrides).train.steps;
    if (steps > 0) {
      overrides.push_back("train.steps=" + std::to_string(std::max<int64_t>(
                                               1, std::llround(static_cast<double>(steps) * fraction))));
    }
  }
  overrides.push_back("train.run_dir=" + table_job_folder(preset, job).string());
  return table_run_config_with(preset, run, overrides);
}

bool table_job_finished(const TablePreset& preset, const TableJob& job) {
  const auto config = table_job_config(preset, job);
  const auto path = train::latest_checkpoint_path(config.train.run_dir);
  if (!fs::exists(path)) return false;
  // A job's folder holds the run of its resolved config only: one trained with other settings (a changed
  // preset or grid choice) is never reused silently.
  return require_trained_with(config, path, "table: run '" + job.name() + "'",
                              "delete " + config.train.run_dir + " to train it again") >= config.train.steps;
}

fs::path table_row_folder(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold) {
  auto folder = fs::path(preset.run_dir) / "rows" / slug(row.name);
  if (seed >= 0 && !preset.seeds.empty()) folder /= fmt::format("seed_{}", seed);
  return with_fold(folder, fold);
}

void record_row_evaluation(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold,
                           const nlohmann::json& results) {
  const auto path = row_evaluation_path(preset, row, seed, fold);
  fs::create_directories(path.parent_path());
  write_file_atomically(path.string(), [&](std::ostream& out) {
    out << nlohmann::json{{"made_from", row_evaluation_key(preset, row, seed, fold)}, {"results", results}}.dump(1)
        << "\n";
  });
}

std::optional<nlohmann::json> recorded_row_evaluation(const TablePreset& preset, const TableRowSpec& row,
                                                      int64_t seed, int64_t fold) {
  const auto path = row_evaluation_path(preset, row, seed, fold);
  if (!fs::exists(path)) return std::nullopt;
  const auto& run = preset.run(row.run);
  if (!run.grid.empty() && !recorded_grid_choice(preset, row.run, fold)) return std::nullopt;
  try {
    std::ifstream in(path);
    auto j = nlohmann::json::parse(in);
    // Results of other settings (a changed preset, row or grid choice) are none: the row is evaluated again.
    // The job's config is compared as read by this build (a key added since, at its default, changes nothing),
    // as a checkpoint's config is (stale_runs.h).
    auto made_from = j.at("made_from");
    made_from["job_config"] =
        to_yaml(parse_config(made_from.at("job_config").get<std::string>(), path.string() + " [made_from.job_config]"));
    if (made_from != row_evaluation_key(preset, row, seed, fold)) return std::nullopt;
    return std::move(j.at("results"));
  } catch (const std::exception&) {
    return std::nullopt;  // unreadable: evaluated again
  }
}

RecordedTablePart recorded_table_part(const TablePreset& preset, const std::vector<TableRowSpec>& rows) {
  const auto recorded = [&](const TableRowSpec& row, int64_t fold) {
    for (const int64_t seed : preset.run_seeds())
      if (!recorded_row_evaluation(preset, row, seed, fold)) return false;
    return true;
  };
  RecordedTablePart part{preset, {}};
  if (preset.folds == std::vector<int64_t>{-1}) {
    for (const auto& row : rows)
      if (recorded(row, -1)) part.rows.push_back(row);
    DND_CHECK(!part.rows.empty(), preset.path, ": no row has every seed's evaluation recorded yet (dnd table ",
              preset.path, " --status says what is still to train)");
    if (part.rows.size() < rows.size())
      part.preset.name += fmt::format(" (recorded so far: {} of {} rows)", part.rows.size(), rows.size());
    return part;
  }
  part.rows = rows;
  part.preset.folds.clear();
  for (const int64_t fold : preset.folds) {
    if (std::all_of(rows.begin(), rows.end(), [&](const TableRowSpec& row) { return recorded(row, fold); }))
      part.preset.folds.push_back(fold);
  }
  DND_CHECK(!part.preset.folds.empty(), preset.path, ": no fold has every row's evaluation recorded yet (dnd table ",
            preset.path, " --status says what is still to train)");
  if (part.preset.folds.size() < preset.folds.size()) {
    part.preset.name += fmt::format(" (recorded so far: folds {} of {})", fmt::join(part.preset.folds, ", "),
                                    preset.folds.size());
  }
  return part;
}

RecordedTablePart train_table(const TablePreset& preset, const TableOptions& options) {
  const auto rows = select_rows(preset, options.rows);
  if (options.recorded_only) return recorded_table_part(preset, rows);
  train_table_jobs(preset, rows, preset.folds, {options.parallel, options.threads, options.quiet, {}, true});
  return {preset, rows};
}

std::vector<TableJob> needed_table_jobs(const TablePreset& preset, const std::vector<TableRowSpec>& rows,
                                        const std::vector<int64_t>& folds) {
  std::set<std::string> needed;
  std::function<void(const TableJob&)> need = [&](const TableJob& job) {
    if (!needed.insert(job.name()).second) return;
    const auto& run = preset.run(job.run);
    if (!run.after.empty())
      need(table_final_job(run.after, job.grid_point >= 0 ? first_seed(preset) : job.seed, job.fold));
    if (job.grid_point >= 0 || run.grid.empty()) return;
    const auto choice = recorded_grid_choice(preset, job.run, job.fold);
    if (!choice) {
      for (int64_t g = 0; g < static_cast<int64_t>(run.grid.size()); ++g) need({job.run, job.fold, g, -1});
    } else if (is_grid_point_alias(preset, job)) {
      need({job.run, job.fold, choice->chosen, -1});  // trained as that point
    }
  };
  for (const int64_t fold : folds) {
    for (const auto& row : rows) {
      for (const int64_t seed : preset.run_seeds()) {
        if (!recorded_row_evaluation(preset, row, seed, fold)) need(table_final_job(row.run, seed, fold));
      }
    }
  }
  std::vector<TableJob> jobs;
  for (const int64_t fold : folds) {
    for (const auto& r : needed_runs(preset, rows)) {
      for (const auto& j : table_run_jobs(preset, r, fold)) {
        if (needed.count(j.name())) jobs.push_back(j);
      }
    }
  }
  return jobs;
}

std::vector<std::string> table_progress_files(const TablePreset& preset) {
  const std::set<std::string> kept{"table_evaluation.json", "val_score.json", "train_seconds.txt", "metrics.csv",
                                   "eval_progress.csv"};
  std::vector<std::string> files;
  if (!fs::exists(preset.run_dir)) return files;
  for (const auto& entry : fs::recursive_directory_iterator(preset.run_dir)) {
    if (!entry.is_regular_file()) continue;
    const auto name = entry.path().filename().string();
    const bool choice = name.rfind("choice", 0) == 0 && entry.path().extension() == ".json" &&
                        entry.path().parent_path().parent_path().filename() == "runs";
    if (kept.count(name) || choice) files.push_back(entry.path().string());
  }
  std::sort(files.begin(), files.end());
  return files;
}

std::string prune_grid_checkpoints(const TablePreset& preset) {
  std::string out;
  uintmax_t freed = 0;
  int64_t folders = 0;
  for (const auto& run : preset.runs) {
    const auto& name = run.name;
    for (const int64_t fold : preset.folds) {
      const auto choice = recorded_grid_choice(preset, name, fold);
      if (!choice) continue;
      const TableJob first_final = table_final_job(name, first_seed(preset), fold);
      for (int64_t g = 0; g < static_cast<int64_t>(run.grid.size()); ++g) {
        if (g == choice->chosen && is_grid_point_alias(preset, first_final)) continue;  // the final job itself
        const auto folder = table_job_folder(preset, {name, fold, g, -1}) / "checkpoints";
        if (!fs::exists(folder)) continue;
        uintmax_t bytes = 0;
        for (const auto& entry : fs::recursive_directory_iterator(folder))
          if (entry.is_regular_file()) bytes += entry.file_size();
        fs::remove_all(folder);
        freed += bytes;
        ++folders;
        out += fmt::format("removed {} ({:.1f} MB)\n", folder.string(), static_cast<double>(bytes) / 1e6);
      }
    }
  }
  return out + fmt::format("{} grid point checkpoint folder(s) removed, {:.1f} MB freed\n", folders,
                           static_cast<double>(freed) / 1e6);
}

void score_table_grid_point(const TablePreset& preset, const TableJob& job) {
  DND_CHECK(job.grid_point >= 0, "table: '", job.name(), "' is no grid point to score");
  DND_CHECK(table_job_finished(preset, job), "table: grid point '", job.name(), "' has not finished");
  score_grid_point(preset, job, task_val_score(preset));
}

void train_table_job(const TablePreset& preset, const TableJob& job, bool quiet) {
  const auto& run = preset.run(job.run);
  if (!run.after.empty()) {
    const auto from = table_final_job(run.after, job.grid_point >= 0 ? first_seed(preset) : job.seed, job.fold);
    DND_CHECK(table_job_finished(preset, from), "table: run '", job.name(), "' starts from '", from.name(),
              "', which has not finished");
  }
  const auto config = table_job_config(preset, job);
  const auto t0 = std::chrono::steady_clock::now();
  const auto outcome = train_config(config, 0, quiet);
  DND_CHECK(outcome.finished, "table: run '", job.name(), "' did not finish");
  const fs::path seconds_file = fs::path(config.train.run_dir) / "train_seconds.txt";
  const double before = std::max(0.0, read_seconds(seconds_file));
  const double seconds = before + std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  write_file_atomically(seconds_file.string(), [&](std::ostream& out) { out << fmt::format("{:.1f}\n", seconds); });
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

std::vector<std::string> split_row_names(const TablePreset& preset, const std::string& list) {
  std::vector<std::string> names;
  for (size_t at = 0; at < list.size();) {
    if (list[at] == ',') {  // an empty entry
      ++at;
      continue;
    }
    const TableRowSpec* best = nullptr;
    for (const auto& row : preset.rows) {
      const size_t end = at + row.name.size();
      if (list.compare(at, row.name.size(), row.name) == 0 && (end == list.size() || list[end] == ',') &&
          (!best || row.name.size() > best->name.size()))
        best = &row;
    }
    if (!best) {
      std::string known;
      for (const auto& row : preset.rows) known += (known.empty() ? "'" : ", '") + row.name + "'";
      throw Error(str_cat(preset.path, ": --rows: no row named '", list.substr(at, list.find(',', at) - at),
                          "' (rows: ", known, ")"));
    }
    names.push_back(best->name);
    at += best->name.size();
  }
  return names;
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

std::string table_status(const TablePreset& preset, const std::vector<TableRowSpec>& rows) {
  // The step of the last row of a job's metrics.csv; 0 where it has none.
  const auto steps_done = [](const fs::path& folder) -> int64_t {
    std::ifstream in(folder / "metrics.csv");
    std::string line, last;
    std::getline(in, line);  // the header
    while (std::getline(in, line)) {
      if (!line.empty()) last = line;
    }
    try {
      return last.empty() ? 0 : std::stoll(last.substr(0, last.find(',')));
    } catch (const std::exception&) {
      return 0;  // a torn row: counted as not started
    }
  };
  std::string out = fmt::format("{}: what `dnd table` still trains (from the job folders under {})\n\n",
                                preset.path, (fs::path(preset.run_dir) / "runs").string());
  out += "| run | jobs finished | steps done | still to train |\n| --- | --- | --- | --- |\n";
  struct RunStatus {
    std::string name, kind;  // kind: the run's config file and stage, whose runs share a rate
    int64_t jobs = 0, finished = 0, steps = 0, done = 0;
    double seconds_per_step = -1;  // of its finished jobs; -1: none timed
  };
  std::set<std::string> needed;
  for (const auto& job : needed_table_jobs(preset, rows, preset.folds)) needed.insert(job.name());
  std::vector<RunStatus> runs;
  for (const auto& name : needed_runs(preset, rows)) {
    const auto& run = preset.run(name);
    RunStatus r;
    r.name = name;
    const auto base = table_run_base_config(preset, run, 0, preset.folds.front());
    r.kind = run.config_path + " stage " + std::to_string(base.train.stage);
    int64_t finished_steps = 0;
    double finished_seconds = 0;
    for (const int64_t fold : preset.folds) {
      const auto choice = run.grid.empty() ? std::optional<GridChoice>() : recorded_grid_choice(preset, name, fold);
      for (const auto& job : table_run_jobs(preset, name, fold)) {
        if (is_grid_point_alias(preset, job)) continue;  // trained as its grid point
        const bool choice_known = job.grid_point >= 0 || run.grid.empty() || choice.has_value();
        const int64_t total = choice_known ? table_job_config(preset, job).train.steps
                                           : table_run_base_config(preset, run, 0, fold).train.steps;
        const auto folder = table_job_folder(preset, job);
        // A job no unrecorded evaluation needs is done; a needed one without its checkpoint starts again.
        const int64_t at = !needed.count(job.name())                                         ? total
                           : fs::exists(train::latest_checkpoint_path(folder.string())) ? std::min(steps_done(folder), total)
                                                                                         : 0;
        ++r.jobs;
        r.steps += total;
        r.done += at;
        if (at < total) continue;
        ++r.finished;
        const double seconds = read_seconds(folder / "train_seconds.txt");
        if (seconds > 0 && total > 0) {
          finished_seconds += seconds;
          finished_steps += total;
        }
      }
    }
    if (finished_steps > 0) r.seconds_per_step = finished_seconds / static_cast<double>(finished_steps);
    runs.push_back(r);
  }
  int64_t all_jobs = 0, all_finished = 0, all_steps = 0, all_done = 0;
  double known_seconds = 0;
  bool every_rate_known = true;
  for (const auto& r : runs) {
    std::string left = "nothing";
    if (r.done < r.steps) {
      // Its own rate, else that of a run of the same config and stage.
      const RunStatus* timed = r.seconds_per_step > 0 ? &r : nullptr;
      for (const auto& other : runs) {
        if (!timed && other.kind == r.kind && other.seconds_per_step > 0) timed = &other;
      }
      if (timed) {
        const double seconds = static_cast<double>(r.steps - r.done) * timed->seconds_per_step;
        known_seconds += seconds;
        left = fmt::format("{} steps, about {} at {}", r.steps - r.done, format_duration(seconds),
                           timed == &r ? std::string("its finished jobs' rate")
                                       : "the rate of " + timed->name + " (same config and stage)");
      } else {
        every_rate_known = false;
        left = fmt::format("{} steps (no finished job to time them by)", r.steps - r.done);
      }
    }
    out += fmt::format("| {} | {} / {} | {} / {} | {} |\n", r.name, r.finished, r.jobs, r.done, r.steps, left);
    all_jobs += r.jobs;
    all_finished += r.finished;
    all_steps += r.steps;
    all_done += r.done;
  }
  out += fmt::format("\n{} of {} jobs finished, {} of {} steps done; the timed rest takes about {} in one process, "
                     "{} at table.parallel = {}{}.\n",
                     all_finished, all_jobs, all_done, all_steps, format_duration(known_seconds),
                     format_duration(known_seconds / static_cast<double>(std::max<int64_t>(1, preset.parallel))),
                     preset.parallel, every_rate_known ? "" : " (runs with no finished job to time them not included)");
  int64_t evaluations = 0, recorded = 0;
  for (const int64_t fold : preset.folds) {
    for (const auto& row : rows) {
      for (const int64_t seed : preset.run_seeds()) {
        ++evaluations;
        recorded += recorded_row_evaluation(preset, row, seed, fold).has_value();
      }
    }
  }
  out += fmt::format("{} of {} row evaluations recorded (`dnd table {} --recorded` writes the table from them).\n",
                     recorded, evaluations, preset.path);
  return out;
}

double table_chain_seconds(const TablePreset& preset, const std::string& run, int64_t fold) {
  double total = 0;
  for (std::string r = run; !r.empty(); r = preset.run(r).after) {
    for (const auto& job : table_run_jobs(preset, r, fold)) {
      if (is_grid_point_alias(preset, job)) continue;  // its time is its grid point's
      const auto folder = job.grid_point < 0 && !preset.run(r).grid.empty() &&
                                  !recorded_grid_choice(preset, r, fold)
                              ? fs::path()
                              : table_job_folder(preset, job);
      const double s = folder.empty() ? -1 : read_seconds(folder / "train_seconds.txt");
      if (s < 0) return -1;
      total += s;
    }
  }
  return total;
}

void train_table_jobs(const TablePreset& preset, const std::vector<TableRowSpec>& rows,
                      const std::vector<int64_t>& folds, const TableTrainingOptions& options) {
  const auto jobs = needed_table_jobs(preset, rows, folds);
  const ValScore score = options.val_score ? options.val_score : task_val_score(preset);
  const int64_t parallel = options.parallel > 0 ? options.parallel : preset.parallel;
  const int64_t cores = std::max<int64_t>(1, std::thread::hardware_concurrency());
  const int64_t threads = options.threads >= 0 ? options.threads : std::max<int64_t>(1, cores / parallel);
  enum class State { kUnknown, kReady, kRunning, kDone, kFailed };
  std::map<std::string, State> state;
  for (const auto& j : jobs) state[j.name()] = State::kUnknown;
  const auto is_done = [&](const TableJob& j) {
    const auto it = state.find(j.name());
    if (it != state.end()) return it->second == State::kDone;
    return table_job_finished(preset, j);  // a job outside this call (another fold's or row's)
  };
  // Side tasks: the rows' evaluations of finished final jobs and, with parallel > 1, the validation scores of
  // finished grid points, each as a child process `dnd table PRESET --evaluate ...` or `--run R --grid-point G
  // --score` that takes a slot before any training job (with parallel <= 1 both run here). In the pool their
  // ids follow the jobs'.
  struct SideTask {
    std::vector<std::string> args;
    fs::path log;
    std::string what;
    std::function<void()> here;
  };
  std::vector<SideTask> side_tasks;
  std::deque<size_t> queued;
  std::set<std::string> side_started;  // what each side task is for: no task is queued twice
  const auto queue_side_task = [&](const std::string& key, SideTask task) {
    if (!side_started.insert(key).second) return;
    task.args.insert(task.args.begin(), {this_executable(), "table", preset.path});
    task.args.insert(task.args.end(), {"--threads", std::to_string(threads), "--quiet"});
    queued.push_back(side_tasks.size());
    side_tasks.push_back(std::move(task));
  };
  const auto& task = task_spec(preset.task);
  DND_CHECK(!options.evaluate_rows || task.evaluate_table_row, preset.path, ": task ", preset.task,
            " has no table rows to evaluate");
  // Updates a job's state from what it waits for: the jobs it starts from, and (a final job of a run with a
  // grid) the grid's choice, made once every point has finished and is scored.
  const auto update = [&](const TableJob& j) {
    auto& s = state[j.name()];
    if (s != State::kUnknown) return;
    const auto& run = preset.run(j.run);
    if (!run.after.empty() &&
        !is_done(table_final_job(run.after, j.grid_point >= 0 ? first_seed(preset) : j.seed, j.fold)))
      return;
    if (j.grid_point < 0 && !run.grid.empty() && !recorded_grid_choice(preset, j.run, j.fold)) {
      for (int64_t g = 0; g < static_cast<int64_t>(run.grid.size()); ++g)
        if (!is_done({j.run, j.fold, g, -1})) return;
      if (parallel > 1) {
        bool scored = true;
        for (int64_t g = 0; g < static_cast<int64_t>(run.grid.size()); ++g) {
          const TableJob point{j.run, j.fold, g, -1};
          if (cached_val_score(preset, point)) continue;
          scored = false;
          std::vector<std::string> args{"--run", j.run, "--grid-point", std::to_string(g), "--score"};
          if (j.fold >= 0) args.insert(args.end(), {"--fold", std::to_string(j.fold)});
          queue_side_task("score " + point.name(), {args, table_job_folder(preset, point) / "score_log.txt",
                                                    "validation score of '" + point.name() + "'", {}});
        }
        if (!scored) return;
      }
      make_grid_choice(preset, j.run, j.fold, score);
    }
    if (is_grid_point_alias(preset, j)) {  // done with its chosen point (trained again where its checkpoint is gone)
      if (is_done({j.run, j.fold, recorded_grid_choice(preset, j.run, j.fold)->chosen, -1})) s = State::kDone;
      return;
    }
    s = table_job_finished(preset, j) ? State::kDone : State::kReady;
  };
  // Each row's unrecorded evaluations of a final job, queued once it has finished.
  std::set<std::string> checked;  // the finished final jobs whose rows are recorded or queued
  const auto queue_evaluations = [&] {
    if (!options.evaluate_rows) return;
    for (const auto& j : jobs) {
      if (j.grid_point >= 0 || state[j.name()] != State::kDone || !checked.insert(j.name()).second) continue;
      for (const auto& row : rows) {
        if (row.run != j.run || recorded_row_evaluation(preset, row, j.seed, j.fold)) continue;
        std::vector<std::string> args{"--evaluate", row.name};
        if (j.seed >= 0) args.insert(args.end(), {"--seed", std::to_string(j.seed)});
        if (j.fold >= 0) args.insert(args.end(), {"--fold", std::to_string(j.fold)});
        const TableRowSpec* spec = &row;
        const int64_t seed = j.seed, fold = j.fold;
        queue_side_task("evaluate " + row.name + " " + j.name(),
                        {args, table_row_folder(preset, row, j.seed, j.fold) / "log.txt",
                         "evaluation of '" + row.name + "' on '" + j.name() + "'",
                         [&, spec, seed, fold] { task.evaluate_table_row(preset, *spec, seed, fold); }});
      }
    }
  };
  int64_t to_train = 0;
  for (const auto& j : jobs) {
    update(j);
    if (state[j.name()] != State::kDone && !is_grid_point_alias(preset, j)) ++to_train;
  }
  std::fprintf(stderr, "table %s: %lld job(s) to train, %lld at a time; logs in %s/runs/RUN/.../log.txt\n",
               preset.name.c_str(), static_cast<long long>(to_train), static_cast<long long>(parallel),
               preset.run_dir.c_str());
  // Ready jobs start fold by fold and, within a fold, the deepest in its chain of runs first: a chain
  // (e.g. ts1, ts2, 10s of one seed) is finished and evaluated before the next is begun, so that a stop
  // leaves few finished runs whose checkpoints a still-needed run starts from.
  const auto depth = [&](const TableJob& j) {
    int64_t d = 0;
    for (std::string r = preset.run(j.run).after; !r.empty(); r = preset.run(r).after) ++d;
    return d;
  };
  std::vector<size_t> start_order(jobs.size());
  for (size_t i = 0; i < jobs.size(); ++i) start_order[i] = i;
  std::stable_sort(start_order.begin(), start_order.end(), [&](size_t a, size_t b) {
    const auto fold_a = std::find(folds.begin(), folds.end(), jobs[a].fold);
    const auto fold_b = std::find(folds.begin(), folds.end(), jobs[b].fold);
    if (fold_a != fold_b) return fold_a < fold_b;
    return depth(jobs[a]) > depth(jobs[b]);
  });
  ProcessPool pool;
  std::vector<std::string> failed;
  const int64_t caller_threads = at::get_num_threads();  // in this process each job sets its own; restored below
  while (true) {
    for (const auto& j : jobs) update(j);
    queue_evaluations();
    // The side tasks first: until recorded, a row's results live only in its job's checkpoint, and a grid's
    // choice holds up the runs after it.
    while (!queued.empty() && (parallel <= 1 || static_cast<int64_t>(pool.running()) < parallel)) {
      auto& t = side_tasks[queued.front()];
      queued.pop_front();
      if (parallel <= 1) {
        t.here();
        continue;
      }
      fs::create_directories(t.log.parent_path());
      pool.start({t.args, t.log.string()}, static_cast<int64_t>(jobs.size() + (&t - side_tasks.data())));
    }
    bool started = false;
    for (const size_t i : start_order) {
      const auto& j = jobs[i];
      if (state[j.name()] != State::kReady) continue;
      if (parallel > 1 && static_cast<int64_t>(pool.running()) >= parallel) break;
      std::fprintf(stderr, "table: training run '%s'\n", j.name().c_str());
      started = true;
      if (parallel <= 1) {
        const int64_t run_threads = table_job_config(preset, j).runtime.threads;
        at::set_num_threads(options.threads >= 0 ? std::max<int64_t>(1, options.threads)
                                                 : (run_threads > 0 ? run_threads : cores));
        train_table_job(preset, j, options.quiet);
        at::set_num_threads(caller_threads);
        state[j.name()] = State::kDone;
        break;  // what this job unblocks is updated first
      }
      std::vector<std::string> args{this_executable(), "table", preset.path, "--run", j.run,
                                    "--threads", std::to_string(threads), "--quiet"};
      if (j.fold >= 0) args.insert(args.end(), {"--fold", std::to_string(j.fold)});
      if (j.grid_point >= 0) args.insert(args.end(), {"--grid-point", std::to_string(j.grid_point)});
      if (j.grid_point < 0 && j.seed >= 0) args.insert(args.end(), {"--seed", std::to_string(j.seed)});
      pool.start({args, (table_job_folder(preset, j) / "log.txt").string()}, static_cast<int64_t>(i));
      state[j.name()] = State::kRunning;
    }
    if (started && parallel <= 1) continue;
    if (pool.running() == 0) break;
    const auto ended = pool.wait_one();
    if (ended.id >= static_cast<int64_t>(jobs.size())) {
      const auto& t = side_tasks[static_cast<size_t>(ended.id) - jobs.size()];
      std::fprintf(stderr, "table: %s %s (%.1f min)\n", t.what.c_str(), ended.ok ? "finished" : "FAILED",
                   ended.seconds / 60);
      if (!ended.ok) failed.push_back(t.log.string());
      continue;
    }
    const auto& j = jobs[static_cast<size_t>(ended.id)];
    std::fprintf(stderr, "table: run '%s' %s (%.1f min)\n", j.name().c_str(), ended.ok ? "finished" : "FAILED",
                 ended.seconds / 60);
    state[j.name()] = ended.ok ? State::kDone : State::kFailed;
    if (!ended.ok) failed.push_back((table_job_folder(preset, j) / "log.txt").string());
  }
  DND_CHECK(failed.empty(), "table: ", failed.size(), " run(s) failed; see ", failed.front(),
            " and rerun the same command (finished runs are kept)");
  int64_t waiting = 0;
  for (const auto& j : jobs) waiting += state[j.name()] != State::kDone;
  DND_CHECK(waiting == 0, "table: ", waiting, " run(s) could not start: the runs they start from failed");
}

std::string table_grid_markdown(const TablePreset& preset, const std::vector<std::string>& runs,
                                const std::vector<int64_t>& folds,
                                const std::map<std::string, std::vector<double>>& final_val) {
  std::string out;
  const auto seeds = preset.run_seeds().size();
  for (const auto& r : runs) {
    const auto& grid = preset.run(r).grid;
    if (grid.empty()) continue;
    out += fmt::format("\nruns.{} ({} points, {} of the steps, first seed):\n", r, grid.size(), preset.run_grid_fraction(r));
    const auto finals = final_val.find(r);
    for (size_t f = 0; f < folds.size(); ++f) {
      const int64_t fold = folds[f];
      const auto choice = recorded_grid_choice(preset, r, fold);
      out += fold < 0 ? std::string() : fmt::format("- fold {}:", fold);
      for (size_t g = 0; g < grid.size(); ++g) {
        const std::string score = choice ? fmt::format("{:.4f}", choice->scores[g]) : std::string("not scored");
        const bool chosen = choice && choice->chosen == static_cast<int64_t>(g);
        out += fold < 0 ? fmt::format("- [{}]: val {}{}\n", fmt::join(grid[g], ", "), score, chosen ? " (chosen)" : "")
                        : fmt::format(" [{}] {}{}", fmt::join(grid[g], ", "), score, chosen ? " (chosen)" : "");
      }
      if (finals != final_val.end() && f < finals->second.size() && std::isfinite(finals->second[f])) {
        const double final_score = finals->second[f];
        const bool above = choice && final_score > choice->scores[static_cast<size_t>(choice->chosen)];
        out += fmt::format("{}final runs (all the steps, mean over {} seed(s)): {:.4f}{}", fold < 0 ? "- " : "; ",
                           seeds, final_score, above ? ", above the chosen point's" : "");
        if (fold < 0) out += "\n";
      }
      if (fold >= 0) out += "\n";
    }
  }
  return out.empty() ? out : "\n## Grids: every point's validation score, the lowest chosen\n" + out;
}

nlohmann::json table_grid_json(const TablePreset& preset, const std::vector<std::string>& runs,
                               const std::vector<int64_t>& folds) {
  auto out = nlohmann::json::object();
  for (const auto& r : runs) {
    if (preset.run(r).grid.empty()) continue;
    for (const int64_t fold : folds) {
      const auto choice = recorded_grid_choice(preset, r, fold);
      out[r][fold < 0 ? std::string("all") : std::to_string(fold)] =
          choice ? nlohmann::json{{"grid", choice->grid}, {"val_scores", choice->scores}, {"chosen", choice->chosen}}
                 : nlohmann::json{{"grid", preset.run(r).grid}, {"chosen", nullptr}};
    }
  }
  return out;
}

}  // namespace dnd::experiments
