#include "src/core/core_team.h"

#include <ATen/Parallel.h>
#include <ATen/core/grad_mode.h>
#include <c10/core/InferenceMode.h>

#include <chrono>
#include <stdexcept>
#include <string>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define DND_SPIN_PAUSE() _mm_pause()
#else
#define DND_SPIN_PAUSE() std::this_thread::yield()
#endif

namespace dnd {
namespace {

thread_local CoreTeam* current_team = nullptr;

// Thrown at a barrier on the ranks that were waiting when another rank threw; `run` reports the first
// exception, not this one.
struct TeamAborted {};

// One check of a waiting rank: the CPU's pause for the first kPausesBeforeYield checks (some tens of
// microseconds; a partner running on another core arrives within about one), then a yield of the core at each
// check. Where more threads are runnable than there are cores (the team beside other processes), the rank
// waited for may not be running, and a rank that only spins would hold a core it may need until the
// scheduler's time slice ends, at every barrier: a step of a few milliseconds then took over a second.
constexpr int kPausesBeforeYield = 2000;
void pause_or_yield(int& checks) {
  if (checks < kPausesBeforeYield) {
    ++checks;
    DND_SPIN_PAUSE();
  } else {
    std::this_thread::yield();
  }
}

}  // namespace

CoreTeam::CoreTeam(int size, double spin_microseconds) : size_(size), spin_microseconds_(spin_microseconds) {
  if (size < 1) throw std::invalid_argument("CoreTeam: size must be >= 1, got " + std::to_string(size));
  for (int rank = 1; rank < size; ++rank) partners_.emplace_back([this, rank] { partner_loop(rank); });
}

CoreTeam::~CoreTeam() {
  {
    const std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  for (auto& partner : partners_) partner.join();
}

void CoreTeam::run_rank(int rank) {
  const Use no_team_inside(nullptr);  // a kernel inside a job runs alone rather than start a job of its own
  try {
    if (rank == 0) {
      (*job_)(rank);
      return;
    }
    // A partner runs with the caller's autograd modes and LibTorch's intra-op thread count (a new thread
    // would otherwise see OpenMP's default of every core).
    c10::InferenceMode inference_mode(inference_);
    at::AutoGradMode grad_mode(grad_enabled_);
    if (at::get_num_threads() != intra_op_threads_) at::init_num_threads();
    (*job_)(rank);
  } catch (const TeamAborted&) {
    // another rank's exception is the one reported
  } catch (...) {
    aborted_.store(true, std::memory_order_release);
    const std::lock_guard<std::mutex> lock(mutex_);
    if (!error_) error_ = std::current_exception();
  }
}

void CoreTeam::partner_loop(int rank) {
  using Clock = std::chrono::steady_clock;
  int64_t seen = 0;
  while (true) {
    // Spin for the next job, then sleep until it comes.
    const auto spin_until =
        Clock::now() + std::chrono::duration_cast<Clock::duration>(
                           std::chrono::duration<double, std::micro>(spin_microseconds_));
    int polls = 0, checks = 0;
    while (job_generation_.load(std::memory_order_acquire) == seen) {
      pause_or_yield(checks);
      if (++polls % 64 == 0 && Clock::now() > spin_until) break;
    }
    if (job_generation_.load(std::memory_order_acquire) == seen) {
      std::unique_lock<std::mutex> lock(mutex_);
      ++sleeping_;
      wake_.wait(lock, [&] { return stop_ || job_generation_.load(std::memory_order_acquire) != seen; });
      --sleeping_;
      if (stop_) return;
    }
    seen = job_generation_.load(std::memory_order_acquire);
    run_rank(rank);
    finished_.fetch_add(1, std::memory_order_acq_rel);
  }
}

void CoreTeam::run(const std::function<void(int rank)>& job) {
  const std::lock_guard<std::mutex> one_job(run_mutex_);
  job_ = &job;
  ++jobs_;
  grad_enabled_ = at::GradMode::is_enabled();
  inference_ = c10::InferenceMode::is_enabled();
  intra_op_threads_ = at::get_num_threads();
  aborted_.store(false, std::memory_order_relaxed);
  finished_.store(0, std::memory_order_relaxed);
  arrived_.store(0, std::memory_order_relaxed);  // a job that threw may have left a barrier half counted
  bool wake = false;
  {
    const std::lock_guard<std::mutex> lock(mutex_);
    error_ = nullptr;
    job_generation_.fetch_add(1, std::memory_order_acq_rel);
    wake = sleeping_ > 0;
  }
  if (wake) wake_.notify_all();
  run_rank(0);
  for (int checks = 0; finished_.load(std::memory_order_acquire) < size_ - 1;) pause_or_yield(checks);
  job_ = nullptr;
  std::exception_ptr error;
  {
    const std::lock_guard<std::mutex> lock(mutex_);
    error = error_;
  }
  if (error) std::rethrow_exception(error);
}

void CoreTeam::barrier() {
  if (size_ == 1) return;
  const int64_t generation = barrier_generation_.load(std::memory_order_acquire);
  if (arrived_.fetch_add(1, std::memory_order_acq_rel) == size_ - 1) {
    arrived_.store(0, std::memory_order_relaxed);
    barrier_generation_.store(generation + 1, std::memory_order_release);
    return;
  }
  for (int checks = 0; barrier_generation_.load(std::memory_order_acquire) == generation;) {
    if (aborted_.load(std::memory_order_acquire)) throw TeamAborted{};
    pause_or_yield(checks);
  }
}

CoreTeam* CoreTeam::current() { return current_team; }

CoreTeam::Use::Use(CoreTeam* team) : previous_(current_team) { current_team = team; }

CoreTeam::Use::~Use() { current_team = previous_; }

}  // namespace dnd
