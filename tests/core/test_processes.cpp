// Child processes of the orchestrating commands die with their parent (src/core/processes.h).
#include "tests/test_support.h"

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <string>
#include <thread>

#include "src/core/processes.h"

namespace {

// Whether `pid` is gone: no such process, or a zombie waiting for whoever adopted it.
bool process_gone(pid_t pid) {
  if (::kill(pid, 0) != 0) return true;
  std::ifstream stat("/proc/" + std::to_string(pid) + "/stat");
  std::string line;
  std::getline(stat, line);
  const auto close = line.rfind(')');
  return close == std::string::npos || (close + 2 < line.size() && line[close + 2] == 'Z');
}

}  // namespace

TEST_CASE("processes: a job started by a pool dies when its parent is killed", "[processes]") {
  dnd::testing::ScratchDir dir("processes");
  const std::string pid_file = dir.file("job.pid");
  // The parent: a process that starts one long job through a ProcessPool and waits for it, as `dnd table` does.
  const pid_t parent = ::fork();
  REQUIRE(parent >= 0);
  if (parent == 0) {
    dnd::ProcessPool pool;
    pool.start({{"/bin/bash", "-c", "echo $$ > '" + pid_file + "'; exec sleep 60"}, dir.file("job.log")}, 0);
    pool.wait_one();
    ::_exit(0);
  }
  pid_t job = 0;
  for (int i = 0; i < 500 && job == 0; ++i) {  // up to 5 s for the job to start
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    std::ifstream in(pid_file);
    in >> job;
  }
  REQUIRE(job > 0);
  CHECK_FALSE(process_gone(job));
  ::kill(parent, SIGKILL);
  ::waitpid(parent, nullptr, 0);
  bool gone = false;
  for (int i = 0; i < 500 && !gone; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    gone = process_gone(job);
  }
  CHECK(gone);
  if (!gone) ::kill(job, SIGKILL);
}
