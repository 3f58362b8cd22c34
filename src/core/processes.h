// Child processes for the orchestrating commands (`dnd crossval`, `dnd table`): each job is this program
// started again with other arguments, its stdout and stderr appended to a log file.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <utility>
#include <vector>

namespace dnd {

struct ProcessJob {
  std::vector<std::string> args;  // args[0]: the executable
  std::string log;                // appended to (its folder is created); empty: this process's stdout/stderr
  std::vector<std::pair<std::string, std::string>> environment = {};  // variables set for the job
};

// Jobs started one by one and waited for as they end, for schedulers whose next job depends on which ended.
class ProcessPool {
 public:
  struct Ended {
    int64_t id = -1;  // the id given to start
    bool ok = false;  // exit status 0
    double seconds = 0;
  };
  pid_t start(const ProcessJob& job, int64_t id);  // returns the job's process id
  size_t running() const { return running_.size(); }
  // Blocks until one running job ends.
  Ended wait_one();
  // Sends SIGTERM to every running job (they are still to be waited for).
  void terminate_all();

 private:
  std::map<pid_t, std::pair<int64_t, std::chrono::steady_clock::time_point>> running_;
};

// Runs `jobs` with at most `parallel` at once; `finished(index, ok, seconds)` is called as each ends (ok:
// exit status 0). Returns, per job, whether it succeeded.
std::vector<bool> run_processes(const std::vector<ProcessJob>& jobs, int64_t parallel,
                                const std::function<void(size_t, bool, double)>& finished = {});

// The path the running executable was started from (/proc/self/exe at the first call), also after a rebuild
// has replaced the file.
std::string this_executable();

}  // namespace dnd
