// Several cores on one small job that has just arrived (an online filter's step at batch 1): the caller and
// persistent partner threads run the same function, each with its rank, and meet at barriers. A job forks
// once; a barrier costs a cache line's trip between the cores (about 0.4 us on this project's 2-core
// machine), where OpenMP's fork and join around each of a step's many small ops costs several times their
// work. The U-Net snapshot runs its layers this way (models/fast/unet_inference.h, `use_team`).
//
// After a job the partners spin for `spin_microseconds`, so that a job that follows soon (the next of K U-Net
// calls) starts at once, then sleep until the next. The partners run with the caller's grad mode, inference
// mode and LibTorch's intra-op thread count; use a team where that count is 1 (LibTorch ops inside a job
// would otherwise fork OpenMP threads onto the team's cores). If any rank throws, the ranks waiting at a
// barrier stop waiting and unwind too, and `run` rethrows the first exception once every rank has returned;
// the team stays usable.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace dnd {

class CoreTeam {
 public:
  // `size` ranks: the caller and size - 1 partner threads (size >= 1).
  explicit CoreTeam(int size = 2, double spin_microseconds = 200);
  ~CoreTeam();  // stops and joins the partners
  CoreTeam(const CoreTeam&) = delete;
  CoreTeam& operator=(const CoreTeam&) = delete;

  int size() const { return size_; }
  // Jobs run since construction.
  int64_t jobs() const { return jobs_; }

  // Runs job(rank) for rank 0 on the calling thread and ranks 1 .. size - 1 on the partners; returns when
  // every rank has returned. One job at a time (a second caller waits for the first).
  void run(const std::function<void(int rank)>& job);

  // Inside a job: returns once every rank has called it (the same number of times).
  void barrier();

  // The team that batch-1 inference kernels on this thread may share their work with (nullptr: none), set
  // for a scope by Use; none inside a job. Kernels that look it up: models/fast/cpu_kernels.h, pointwise_conv_for_inference.
  static CoreTeam* current();
  class Use {
   public:
    explicit Use(CoreTeam* team);
    ~Use();
    Use(const Use&) = delete;
    Use& operator=(const Use&) = delete;

   private:
    CoreTeam* previous_;
  };

 private:
  void partner_loop(int rank);
  void run_rank(int rank);

  const int size_;
  const double spin_microseconds_;
  std::mutex run_mutex_;  // one job at a time
  const std::function<void(int)>* job_ = nullptr;
  int64_t jobs_ = 0;
  bool grad_enabled_ = false, inference_ = false;  // the caller's, for the partners
  int intra_op_threads_ = 1;

  alignas(64) std::atomic<int64_t> job_generation_{0};  // changed under mutex_ when a job starts
  alignas(64) std::atomic<int> finished_{0};            // partners done with the current job
  alignas(64) std::atomic<int> arrived_{0};             // ranks at the current barrier
  alignas(64) std::atomic<int64_t> barrier_generation_{0};
  alignas(64) std::atomic<bool> aborted_{false};        // a rank threw: barriers stop waiting

  std::mutex mutex_;  // guards sleeping_, stop_, error_ and the wake-up of sleeping partners
  std::condition_variable wake_;
  int sleeping_ = 0;
  bool stop_ = false;
  std::exception_ptr error_;
  std::vector<std::thread> partners_;  // last: started after the members they read
};

}  // namespace dnd
