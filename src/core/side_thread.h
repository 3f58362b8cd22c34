// A persistent second thread that runs one job beside the caller's own work: latency at batch 1, where a
// single intra-op thread per job uses two cores better than two intra-op threads on one job (each small op
// then pays OpenMP's fork and join). The online disk filter encodes the prediction heatmap here while the
// caller encodes the frame (experiments/benchmark.h, filter_step_b1_kK_beside).
//
// The job runs with the caller's grad mode, inference mode and intra-op thread count (LibTorch's
// process-wide setting), so use it where that is 1 (`runtime.threads: 1`); otherwise both would fork OpenMP
// teams on the same cores.
#pragma once

#include <condition_variable>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>

namespace dnd {

class SideThread {
 public:
  SideThread();
  ~SideThread();  // stops and joins the thread
  SideThread(const SideThread&) = delete;
  SideThread& operator=(const SideThread&) = delete;

  // Runs `job` on the side thread and `here` on the calling thread, and returns when both have finished.
  // An exception from either is rethrown here (the caller's first) once both have finished.
  void run_beside(const std::function<void()>& here, const std::function<void()>& job);

 private:
  void loop();

  std::mutex mutex_;
  std::condition_variable changed_;
  const std::function<void()>* job_ = nullptr;  // set while a job is pending or running
  bool grad_enabled_ = false, inference_ = false, done_ = false, stop_ = false;
  int intra_op_threads_ = 1;  // the caller's at::get_num_threads() when it handed over the job
  std::exception_ptr error_;
  std::thread thread_;  // last: starts after the members it reads
};

}  // namespace dnd
