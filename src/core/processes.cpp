#include "src/core/processes.h"

#include <cerrno>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#ifdef __linux__
#include <sys/prctl.h>
#endif
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>

#include "src/core/check.h"

namespace dnd {
namespace {

pid_t spawn(const ProcessJob& job) {
  DND_CHECK(!job.args.empty(), "run_processes: a job without a command");
  // Everything the child needs is built before fork: between fork and exec it only makes system calls.
  std::vector<char*> argv;
  for (const auto& a : job.args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  std::vector<std::string> variables;  // this process's environment with the job's variables set
  for (char** e = environ; *e != nullptr; ++e) {
    const std::string entry(*e);
    const bool replaced = std::any_of(job.environment.begin(), job.environment.end(), [&](const auto& v) {
      return entry.compare(0, v.first.size() + 1, v.first + "=") == 0;
    });
    if (!replaced) variables.push_back(entry);
  }
  for (const auto& [name, value] : job.environment) variables.push_back(name + "=" + value);
  std::vector<char*> envp;
  for (auto& v : variables) envp.push_back(v.data());
  envp.push_back(nullptr);
  const pid_t parent = getpid();
  const pid_t pid = fork();
  DND_CHECK(pid >= 0, "cannot start '", job.args[0], "' (fork failed)");
  if (pid == 0) {
#ifdef __linux__
    // A child dies with its parent (a killed `dnd table` or `dnd crossval` leaves no run training on, holding
    // its lock); it resumes from its last checkpoint when the parent is started again.
    prctl(PR_SET_PDEATHSIG, SIGTERM);
    if (getppid() != parent) _exit(1);  // the parent died before prctl
#endif
    if (!job.log.empty()) {
      const int fd = open(job.log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
      if (fd >= 0) {
        dup2(fd, 1);
        dup2(fd, 2);
      }
    }
    // While a rebuild replaces the executable it is briefly missing or busy: retry for up to 30 s.
    for (int attempt = 0; attempt < 60; ++attempt) {
      execve(argv[0], argv.data(), envp.data());
      if (errno != ENOENT && errno != ETXTBSY) break;
      usleep(500000);
    }
    static const char message[] = "execve failed\n";
    [[maybe_unused]] const auto written = write(2, message, sizeof(message) - 1);
    _exit(127);
  }
  return pid;
}

}  // namespace

pid_t ProcessPool::start(const ProcessJob& job, int64_t id) {
  if (!job.log.empty()) std::filesystem::create_directories(std::filesystem::path(job.log).parent_path());
  const pid_t pid = spawn(job);
  running_[pid] = {id, std::chrono::steady_clock::now()};
  return pid;
}

ProcessPool::Ended ProcessPool::wait_one() {
  DND_CHECK(!running_.empty(), "ProcessPool::wait_one: nothing is running");
  while (true) {
    int status = 0;
    const pid_t pid = waitpid(-1, &status, 0);
    DND_CHECK(pid >= 0, "ProcessPool::wait_one: waitpid failed");
    const auto it = running_.find(pid);
    if (it == running_.end()) continue;
    Ended ended{it->second.first, WIFEXITED(status) && WEXITSTATUS(status) == 0,
                std::chrono::duration<double>(std::chrono::steady_clock::now() - it->second.second).count()};
    running_.erase(it);
    return ended;
  }
}

void ProcessPool::terminate_all() {
  for (const auto& [pid, job] : running_) kill(pid, SIGTERM);
}

std::vector<bool> run_processes(const std::vector<ProcessJob>& jobs, int64_t parallel,
                                const std::function<void(size_t, bool, double)>& finished) {
  std::vector<bool> ok(jobs.size(), false);
  ProcessPool pool;
  size_t next = 0;
  const auto limit = static_cast<size_t>(std::max<int64_t>(1, parallel));
  while (next < jobs.size() || pool.running() > 0) {
    while (next < jobs.size() && pool.running() < limit) {
      pool.start(jobs[next], static_cast<int64_t>(next));
      ++next;
    }
    const auto ended = pool.wait_one();
    const auto index = static_cast<size_t>(ended.id);
    ok[index] = ended.ok;
    if (finished) finished(index, ended.ok, ended.seconds);
  }
  return ok;
}

std::string this_executable() {
  // Read once, at the first call (main makes it at start-up): a rebuild replaces the file while a long command
  // runs, and the link then names the old file under a temporary name, or reads "PATH (deleted)"; the build at
  // the path the process was started from is the one to run.
  static const std::string path = [] {
    std::string p = std::filesystem::read_symlink("/proc/self/exe").string();
    const std::string deleted = " (deleted)";
    if (p.size() > deleted.size() && p.compare(p.size() - deleted.size(), deleted.size(), deleted) == 0)
      p.resize(p.size() - deleted.size());
    return p;
  }();
  return path;
}

}  // namespace dnd
