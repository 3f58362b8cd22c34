#include "src/core/run_lock.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <string>

#include "src/core/check.h"

namespace dnd {

RunLock::RunLock(const std::string& run_dir) {
  const auto path = (std::filesystem::path(run_dir) / "lock").string();
  fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  DND_CHECK(fd_ >= 0, "cannot open the run folder's lock '", path, "': ", std::strerror(errno));
  if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
    char holder[32] = {0};
    const auto n = ::pread(fd_, holder, sizeof(holder) - 1, 0);
    ::close(fd_);
    fd_ = -1;
    throw Error("the run folder '" + run_dir + "' is in use by another training (pid " +
                (n > 0 ? std::string(holder, static_cast<size_t>(n)) : std::string("unknown")) +
                "); wait for it, or give this run another train.run_dir");
  }
  const auto pid = std::to_string(::getpid());
  if (::ftruncate(fd_, 0) == 0) {
    const auto written = ::pwrite(fd_, pid.data(), pid.size(), 0);
    (void)written;  // the pid is only for the message above
  }
}

RunLock::~RunLock() {
  if (fd_ >= 0) ::close(fd_);  // closing releases the flock
}

}  // namespace dnd
