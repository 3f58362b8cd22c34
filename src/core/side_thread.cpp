#include "src/core/side_thread.h"

#include <ATen/Parallel.h>
#include <ATen/core/grad_mode.h>
#include <c10/core/InferenceMode.h>

namespace dnd {

SideThread::SideThread() : thread_([this] { loop(); }) {}

SideThread::~SideThread() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  changed_.notify_all();
  thread_.join();
}

void SideThread::loop() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    changed_.wait(lock, [&] { return stop_ || (job_ != nullptr && !done_); });
    if (stop_) return;
    const auto* job = job_;
    const bool grad = grad_enabled_, inference = inference_;
    const int threads = intra_op_threads_;
    lock.unlock();
    std::exception_ptr error;
    try {
      c10::InferenceMode inference_mode(inference);
      at::AutoGradMode grad_mode(grad);
      // LibTorch's intra-op thread count, which a new thread does not have (it sees OpenMP's default of
      // every core).
      if (at::get_num_threads() != threads) at::init_num_threads();
      (*job)();
    } catch (...) {
      error = std::current_exception();
    }
    lock.lock();
    error_ = error;
    done_ = true;
    changed_.notify_all();
  }
}

void SideThread::run_beside(const std::function<void()>& here, const std::function<void()>& job) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    job_ = &job;
    grad_enabled_ = at::GradMode::is_enabled();
    inference_ = c10::InferenceMode::is_enabled();
    intra_op_threads_ = at::get_num_threads();
    done_ = false;
    error_ = nullptr;
  }
  changed_.notify_all();
  std::exception_ptr here_error;
  try {
    here();
  } catch (...) {
    here_error = std::current_exception();
  }
  std::exception_ptr job_error;
  {
    std::unique_lock<std::mutex> lock(mutex_);
    changed_.wait(lock, [&] { return done_; });
    job_ = nullptr;
    job_error = error_;
  }
  if (here_error) std::rethrow_exception(here_error);
  if (job_error) std::rethrow_exception(job_error);
}

}  // namespace dnd
