// Training the runs of a table preset (experiments/table_preset.h), for `dnd table` of both tasks: every job a
// table's rows need, each after the jobs it starts from (per fold for KITTI), in this process or as child
// processes (`dnd table PRESET --run NAME [--fold K] [--grid-point G | --seed S]`, which a cluster can also
// start as one job each). A job whose checkpoint has reached train.steps is finished and skipped; an
// interrupted one resumes.
//
// A row's evaluation of a final job is recorded in its row folder as soon as the job has finished
// (record_row_evaluation); from then on the table needs that job's checkpoint only for the jobs that start
// from it. A table is therefore continued on another machine from its small files alone
// (table_progress_files: the recorded evaluations, grid choices and scores, training times and curves):
// only the jobs that an unrecorded evaluation still needs are trained again.
//
// The jobs of a run on a fold:
//   grid point G (where the run has a grid)  <run_dir>/runs/RUN/grid_G[/fold_K]: the run's overrides, then
//       its grid point G, on the first seed, train.steps x table.grid_fraction, from the first seed's final
//       job of `after`. When every point has finished, each is scored on validation (TaskSpec's
//       table_val_score: disk val RMSE, KITTI the fold's validation m/m), cached in the point's
//       val_score.json, and the lowest is chosen: <run_dir>/runs/RUN/choice[_fold_K].json.
//   final, seed S                           <run_dir>/runs/RUN[/seed_S][/fold_K] (seed_S with table.seeds):
//       the chosen point at the full budget with seed=S, from the same seed's final job of `after`. With
//       table.grid_fraction 1 the first seed's final job is its chosen grid point (trained once).
// Rows evaluate final jobs only: the test split never sees an unchosen point.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "experiments/table_preset.h"

namespace dnd::experiments {

// What `dnd table` is asked for, for the tables of both tasks.
// The row names of a comma-separated list such as `dnd table --rows` takes: at each position the longest name
// of a preset row that the list continues with, up to a comma or its end (so a name may hold commas, as
// "DnD (3L), mean of 8 samples"). Throws naming the preset, the text left and the rows there are.
std::vector<std::string> split_row_names(const TablePreset& preset, const std::string& list);

struct TableOptions {
  std::vector<std::string> rows;  // names of the rows to produce; empty = all
  int64_t parallel = 0;           // 0 = table.parallel
  int64_t threads = -1;           // intra-op threads per run process; -1 = cores / parallel
  bool quiet = false;
  // Write the table from the recorded evaluations alone (recorded_table_part), training and evaluating
  // nothing: what has finished so far.
  bool recorded_only = false;
};

struct TableJob {
  std::string run;
  int64_t fold = -1;        // KITTI: the fold; disk: -1
  int64_t grid_point = -1;  // >= 0: this point of the run's grid; -1: a final job
  int64_t seed = -1;        // a final job's seed (a value of table.seeds); -1: the config's own (no table.seeds)
  std::string name() const;  // "RUN[/grid_G][/seed_S][/fold_K]"
};

// The validation score of a grid point's checkpoint (lower is better); `out_dir` is for its report files.
using ValScore = std::function<double(const Config& job_config, const std::string& checkpoint,
                                      const std::string& out_dir)>;

struct TableTrainingOptions {
  int64_t parallel = 0;  // jobs at once; 0 = table.parallel
  int64_t threads = -1;  // intra-op threads per job; -1 = cores / parallel
  bool quiet = false;
  ValScore val_score;  // empty: the task's (experiments/tasks.h)
  // Evaluate every unrecorded row on each final job as soon as it has finished (and on those finished before
  // the call) with the task's evaluate_table_row: in this process, or with parallel > 1 as a child process
  // `dnd table PRESET --evaluate ROW [--seed S] [--fold K]` that takes a slot before any training job (as the
  // grid points' validation scores do then). false: the rows are evaluated by the caller afterwards.
  bool evaluate_rows = false;
};

// The jobs of `run` on `fold`: its grid points (if any), then one final job per seed of preset.run_seeds().
std::vector<TableJob> table_run_jobs(const TablePreset& preset, const std::string& run, int64_t fold);
// The final job of `run` for `seed` (a value of preset.run_seeds()) on `fold`.
TableJob table_final_job(const std::string& run, int64_t seed, int64_t fold);

// The chosen point of a run's grid on a fold: every point's validation score and the index of the lowest.
struct GridChoice {
  std::vector<std::vector<std::string>> grid;
  std::vector<double> scores;
  int64_t chosen = -1;
};
// The choice recorded for the run's current grid; nullopt where the run has no grid or none is recorded.
std::optional<GridChoice> recorded_grid_choice(const TablePreset& preset, const std::string& run, int64_t fold);
// The index of the lowest finite score; throws naming `where` when none is finite.
int64_t lowest_score(const std::vector<double>& scores, const std::string& where);

// The folder a job trains in (see above); a final job that is a grid point needs the recorded choice.
std::filesystem::path table_job_folder(const TablePreset& preset, const TableJob& job);
// The resolved config of a job (see above); a final job of a run with a grid needs the recorded choice.
Config table_job_config(const TablePreset& preset, const TableJob& job);

// The folder of a row's evaluations of its final job for `seed` (a value of preset.run_seeds()) on `fold`:
// <run_dir>/rows/<slug of the row's name>[/seed_S (with table.seeds)][/fold_K].
std::filesystem::path table_row_folder(const TablePreset& preset, const TableRowSpec& row, int64_t seed,
                                       int64_t fold);

// A row's evaluation of its final job, kept in the row folder's table_evaluation.json beside what it was
// made from: the job's resolved config (as YAML), the row's filter and evaluation settings and the preset's
// evaluation settings (table.belief_samples, table.eval_trajectories). `results` is the task's (any JSON).
// Recorded results are returned only for the same settings (and a recorded grid choice); nullopt otherwise.
void record_row_evaluation(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold,
                           const nlohmann::json& results);
std::optional<nlohmann::json> recorded_row_evaluation(const TablePreset& preset, const TableRowSpec& row,
                                                      int64_t seed, int64_t fold);

// What of a table is recorded so far: the preset restricted to the folds on which every row of `rows` has
// every seed's evaluation recorded (KITTI; disk: `rows` restricted to those recorded for every seed), its
// name saying how much of it that is. Throws, pointing to --status, where nothing is.
struct RecordedTablePart {
  TablePreset preset;
  std::vector<TableRowSpec> rows;
};
RecordedTablePart recorded_table_part(const TablePreset& preset, const std::vector<TableRowSpec>& rows);

// What `dnd table` does before it writes a table: the selected rows (options.rows) of `preset` on its folds,
// every job they need trained and every row evaluated as its job finishes (train_table_jobs); with
// options.recorded_only nothing, and the recorded part instead. Returns the preset and rows to write.
RecordedTablePart train_table(const TablePreset& preset, const TableOptions& options);

// The jobs that the unrecorded evaluations of `rows` on `folds` still need, each once, in training order
// (fold-major, every run after the runs it starts from): a final job whose evaluation is not recorded, the
// final jobs it starts from, and the grid points of runs whose choice is not recorded.
std::vector<TableJob> needed_table_jobs(const TablePreset& preset, const std::vector<TableRowSpec>& rows,
                                        const std::vector<int64_t>& folds);

// The files from which `dnd table` continues the table on another machine without the checkpoints (the
// recorded row evaluations, grid choices and scores, training times, metrics and evaluation curves), relative
// to the working directory in the form preset.run_dir has: e.g. for `git add -f`.
std::vector<std::string> table_progress_files(const TablePreset& preset);

// Deletes the checkpoint folders of the grid points whose run's choice on their fold is recorded (every point
// but a chosen one that is also its run's first final job, with table.grid_fraction 1): the table never reads
// them again (its final jobs train from `after`, and the grid's val scores are cached). Returns what was
// removed, one line per folder with its size, and the sum (`dnd table PRESET --prune-grid-checkpoints`).
std::string prune_grid_checkpoints(const TablePreset& preset);

// Whether the job's last checkpoint has reached train.steps; throws, naming the folder and the differing
// settings, when that checkpoint was trained with another config than the job's.
bool table_job_finished(const TablePreset& preset, const TableJob& job);

// What `dnd table` still has to train for `rows` (`dnd table PRESET --status`), from the job folders' files
// alone: per run, its jobs finished of all (over the folds; a job no unrecorded evaluation needs counts as
// finished), the optimiser steps done of all (metrics.csv of a job with a checkpoint; a final job whose grid
// choice is not yet made counts its run's full steps), and the time the remaining
// steps take at the rate of the run's finished jobs (train_seconds.txt), or of another run of the same config
// file and stage; then the sums, the time as one process's and over table.parallel processes.
std::string table_status(const TablePreset& preset, const std::vector<TableRowSpec>& rows);

// Scores a finished grid point on validation with the task's score and caches it in its folder's
// val_score.json, in this process (what `dnd table --parallel` starts for each point as
// `dnd table PRESET --run R --grid-point G [--fold K] --score`).
void score_table_grid_point(const TablePreset& preset, const TableJob& job);

// Trains one job in this process (resumes; records its training time in RUN_DIR/train_seconds.txt).
void train_table_job(const TablePreset& preset, const TableJob& job, bool quiet);

// The runs the rows need, each after the runs it starts from.
std::vector<std::string> needed_runs(const TablePreset& preset, const std::vector<TableRowSpec>& rows);

// Trains every unfinished job that the unrecorded evaluations of `rows` on `folds` ({-1} for disk) need
// (needed_table_jobs), each after the jobs it starts from, makes every grid choice, and evaluates each row on
// each final job as it finishes (options.evaluate_rows); throws naming the logs of failed jobs.
void train_table_jobs(const TablePreset& preset, const std::vector<TableRowSpec>& rows,
                      const std::vector<int64_t>& folds, const TableTrainingOptions& options);

// The training seconds of a run and the runs it starts from on `fold`, every job of each (grid points and
// every seed): what the row cost to train; -1 when one of them is unknown.
double table_chain_seconds(const TablePreset& preset, const std::string& run, int64_t fold);

// Every grid of `runs` on `folds` as a section of table.md (each point's overrides, val score, the choice)
// and as JSON ({run: {fold or "all": {grid, val_scores, chosen}}}); empty where no run has a grid. With
// `final_val` (per run, per fold in `folds` order; experiments/table_checks.h final_val_scores), the val
// score of the run's final jobs beside the choice, marked where it is above the chosen point's.
std::string table_grid_markdown(const TablePreset& preset, const std::vector<std::string>& runs,
                                const std::vector<int64_t>& folds,
                                const std::map<std::string, std::vector<double>>& final_val = {});
nlohmann::json table_grid_json(const TablePreset& preset, const std::vector<std::string>& runs,
                               const std::vector<int64_t>& folds);

// The rows of `preset` named in `names` (all when empty); an unknown name is an error naming the preset.
std::vector<TableRowSpec> select_rows(const TablePreset& preset, const std::vector<std::string>& names);

}  // namespace dnd::experiments
