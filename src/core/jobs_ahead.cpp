#include "src/core/jobs_ahead.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace dnd {
namespace {

void check_per_take(int64_t per_take) {
  if (per_take < 1)
    throw std::invalid_argument("JobsAhead::take_all: per_take must be >= 1, got " + std::to_string(per_take));
}

}  // namespace

JobsAhead::JobsAhead(int64_t count, std::function<void(int64_t, int64_t)> job)
    : job_(std::move(job)), done_(static_cast<size_t>(count < 0 ? 0 : count), 0) {
  if (count < 0) throw std::invalid_argument("JobsAhead: the job count must be >= 0, got " + std::to_string(count));
}

void JobsAhead::take(std::unique_lock<std::mutex>& lock, int64_t per_take) {
  const int64_t first = next_, count = std::min(per_take, static_cast<int64_t>(done_.size()) - first);
  next_ += count;
  lock.unlock();
  std::exception_ptr error;
  try {
    job_(first, count);
  } catch (...) {
    error = std::current_exception();
  }
  lock.lock();
  if (error && !error_) error_ = error;
  std::fill_n(done_.begin() + first, count, 1);
  changed_.notify_all();
}

void JobsAhead::take_all(int64_t per_take) {
  check_per_take(per_take);
  std::unique_lock<std::mutex> lock(mutex_);
  while (!cancelled_ && !error_ && next_ < static_cast<int64_t>(done_.size())) take(lock, per_take);
}

void JobsAhead::wait_for(int64_t index) {
  if (index < 0 || index >= static_cast<int64_t>(done_.size()))
    throw std::out_of_range("JobsAhead::wait_for: job " + std::to_string(index) + " of " +
                            std::to_string(done_.size()));
  std::unique_lock<std::mutex> lock(mutex_);
  while (!done_[static_cast<size_t>(index)] && !error_) {
    if (!cancelled_ && next_ < static_cast<int64_t>(done_.size())) {
      take(lock, 1);
    } else if (index >= next_) {
      throw std::logic_error("JobsAhead::wait_for: job " + std::to_string(index) + " was cancelled");
    } else {
      changed_.wait(lock);
    }
  }
  if (error_) std::rethrow_exception(error_);
}

void JobsAhead::cancel() {
  std::lock_guard<std::mutex> lock(mutex_);
  cancelled_ = true;
}

}  // namespace dnd
