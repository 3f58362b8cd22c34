// Training the runs of a table preset (experiments/table_preset.h), for `dnd table` of both tasks: every run
// a table's rows need, each after the run it starts from (per fold for KITTI), in this process or as child
// processes (`dnd table PRESET --run NAME [--fold K]`, which a cluster can also start as one job each). A run
// whose checkpoint has reached train.steps is finished and skipped; an interrupted one resumes.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "experiments/table_preset.h"

namespace dnd::experiments {

// One training job: a run of the preset, on fold `fold` (KITTI) or -1 (disk).
// What `dnd table` is asked for, for the tables of both tasks.
struct TableOptions {
  std::vector<std::string> rows;  // names of the rows to produce; empty = all
  int64_t parallel = 0;           // 0 = table.parallel
  int64_t threads = -1;           // intra-op threads per run process; -1 = cores / parallel
  bool quiet = false;
};

struct TableJob {
  std::string run;
  int64_t fold = -1;
  std::string name() const;  // "run" or "run/fold_K"
};

struct TableTrainingOptions {
  int64_t parallel = 0;  // jobs at once; 0 = table.parallel
  int64_t threads = -1;  // intra-op threads per job; -1 = cores / parallel
  bool quiet = false;
};

// Whether the job's last checkpoint has reached train.steps.
bool table_job_finished(const TablePreset& preset, const TableJob& job);

// Trains one job in this process (resumes; records its training time in RUN_DIR/train_seconds.txt).
void train_table_job(const TablePreset& preset, const TableJob& job, bool quiet);

// The runs the rows need, each after the runs it starts from.
std::vector<std::string> needed_runs(const TablePreset& preset, const std::vector<TableRowSpec>& rows);

// Trains every unfinished job of `runs` x `folds` ({-1} for disk), each after its run's `after` on the same
// fold; throws naming the logs of failed jobs.
void train_table_jobs(const TablePreset& preset, const std::vector<std::string>& runs,
                      const std::vector<int64_t>& folds, const TableTrainingOptions& options);

// The training seconds of a run and the runs it starts from on `fold`; -1 when one of them is unknown.
double table_chain_seconds(const TablePreset& preset, const std::string& run, int64_t fold);

// The rows of `preset` named in `names` (all when empty); an unknown name is an error naming the preset.
std::vector<TableRowSpec> select_rows(const TablePreset& preset, const std::vector<std::string>& names);

}  // namespace dnd::experiments
