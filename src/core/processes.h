// Child processes for the orchestrating commands (`dnd crossval`, `dnd table`): each job is this program
// started again with other arguments, its stdout and stderr appended to a log file, `parallel` at a time.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace dnd {

struct ProcessJob {
  std::vector<std::string> args;  // args[0]: the executable
  std::string log;                // appended to
};

// Runs `jobs` with at most `parallel` at once; `finished(index, ok, seconds)` is called as each ends (ok:
// exit status 0). Returns, per job, whether it succeeded.
std::vector<bool> run_processes(const std::vector<ProcessJob>& jobs, int64_t parallel,
                                const std::function<void(size_t, bool, double)>& finished = {});

// The path of the running executable (/proc/self/exe).
std::string this_executable();

}  // namespace dnd
