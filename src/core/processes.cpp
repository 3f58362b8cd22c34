#include "src/core/processes.h"

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <map>

#include "src/core/check.h"

namespace dnd {
namespace {

pid_t spawn(const ProcessJob& job) {
  DND_CHECK(!job.args.empty(), "run_processes: a job without a command");
  const pid_t pid = fork();
  DND_CHECK(pid >= 0, "cannot start '", job.args[0], "' (fork failed)");
  if (pid == 0) {
    const int fd = open(job.log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
    if (fd >= 0) {
      dup2(fd, 1);
      dup2(fd, 2);
    }
    std::vector<char*> argv;
    for (const auto& a : job.args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    std::perror("execv");
    _exit(127);
  }
  return pid;
}

}  // namespace

std::vector<bool> run_processes(const std::vector<ProcessJob>& jobs, int64_t parallel,
                                const std::function<void(size_t, bool, double)>& finished) {
  std::vector<bool> ok(jobs.size(), false);
  std::map<pid_t, std::pair<size_t, std::chrono::steady_clock::time_point>> running;
  size_t next = 0;
  const auto limit = static_cast<size_t>(std::max<int64_t>(1, parallel));
  while (next < jobs.size() || !running.empty()) {
    while (next < jobs.size() && running.size() < limit) {
      std::filesystem::create_directories(std::filesystem::path(jobs[next].log).parent_path());
      running[spawn(jobs[next])] = {next, std::chrono::steady_clock::now()};
      ++next;
    }
    int status = 0;
    const pid_t pid = waitpid(-1, &status, 0);
    if (pid < 0) break;
    const auto it = running.find(pid);
    if (it == running.end()) continue;
    const auto [index, start] = it->second;
    running.erase(it);
    ok[index] = WIFEXITED(status) && WEXITSTATUS(status) == 0;
    if (finished) {
      finished(index, ok[index], std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
    }
  }
  return ok;
}

std::string this_executable() { return std::filesystem::read_symlink("/proc/self/exe").string(); }

}  // namespace dnd
