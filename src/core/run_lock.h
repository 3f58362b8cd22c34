// An exclusive lock on a run folder (<run_dir>/lock, flock), so that two trainings never write one run's
// metrics and checkpoints at once. The lock goes with the process (also when it is killed); the file keeps
// the holder's pid for the message a second process gets.
#pragma once

#include <string>

namespace dnd {

class RunLock {
 public:
  // Takes the lock or throws dnd::Error naming the folder and the pid that holds it.
  explicit RunLock(const std::string& run_dir);
  ~RunLock();
  RunLock(const RunLock&) = delete;
  RunLock& operator=(const RunLock&) = delete;

 private:
  int fd_ = -1;
};

}  // namespace dnd
