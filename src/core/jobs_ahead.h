// Independent jobs 0 .. count-1 done ahead of a consumer that needs them in order, by two threads: a
// SideThread takes them one group after the other (`take_all`), and the consumer, when the job it needs next
// is not done yet, takes the next untaken job itself instead of waiting (`wait_for`). A group is up to
// `per_take` consecutive untaken jobs, run by one call of the job function (which may do them together, e.g.
// encode several frames as one batch). The disk filter encodes the frames of a recorded sequence this way
// while it steps through them (DiskDndFilter::run_pipelined): both cores encode whenever the update's chain
// does not need one.
//
//   JobsAhead jobs(n, [&](int64_t first, int64_t count) { results[first .. first+count-1] = work(...); });
//   side.run_beside([&] { for (int64_t i = 0; i < n; ++i) { jobs.wait_for(i); use(results[i]); } },
//                   [&] { jobs.take_all(4); });
//
// A job's exception is rethrown by the wait_for that needs that job (or by take_all's caller, for a job taken
// there once the consumer stopped); after an error no new job is taken. A consumer that stops early calls
// cancel() so that take_all returns without doing the rest.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <exception>
#include <functional>
#include <mutex>
#include <vector>

namespace dnd {

class JobsAhead {
 public:
  // job(first, count) does jobs first .. first + count - 1 (count >= 1).
  JobsAhead(int64_t count, std::function<void(int64_t first, int64_t count)> job);

  // Takes groups of up to `per_take` (>= 1) untaken jobs until none is left or cancel(); returns when its
  // last group is done.
  void take_all(int64_t per_take = 1);
  // Returns once job `index` is done, taking untaken jobs here one at a time while it is running elsewhere.
  // Rethrows the exception of a failed job (any job: after an error the results are not all there); throws
  // std::logic_error for a job that cancel() left untaken.
  void wait_for(int64_t index);
  // No job is taken after this (running ones finish).
  void cancel();

 private:
  // Takes the next group of up to `per_take` jobs (under the lock), runs it without the lock, records its
  // end and wakes the waiters.
  void take(std::unique_lock<std::mutex>& lock, int64_t per_take);

  std::function<void(int64_t, int64_t)> job_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::vector<char> done_;
  int64_t next_ = 0;  // the lowest untaken job
  bool cancelled_ = false;
  std::exception_ptr error_;
};

}  // namespace dnd
