#include "tests/test_support.h"

#include <ATen/core/grad_mode.h>
#include <torch/torch.h>

#include <atomic>
#include <stdexcept>
#include <thread>
#include <vector>

#include "src/core/jobs_ahead.h"
#include "src/core/side_thread.h"

TEST_CASE("SideThread: runs the job beside the caller, with its grad mode, and rethrows", "[core][parallel]") {
  dnd::SideThread side;
  SECTION("both run, the job on another thread, every time") {
    for (int round = 0; round < 3; ++round) {
      std::thread::id job_thread;
      int here = 0, job = 0;
      side.run_beside([&] { here = round + 1; },
                      [&] {
                        job = 10 * (round + 1);
                        job_thread = std::this_thread::get_id();
                      });
      CHECK(here == round + 1);
      CHECK(job == 10 * (round + 1));
      CHECK(job_thread != std::this_thread::get_id());
    }
  }
  SECTION("the job sees the caller's grad mode") {
    bool seen = true;
    {
      torch::NoGradGuard no_grad;
      side.run_beside([] {}, [&] { seen = at::GradMode::is_enabled(); });
    }
    CHECK_FALSE(seen);
    side.run_beside([] {}, [&] { seen = at::GradMode::is_enabled(); });
    CHECK(seen);
  }
  SECTION("an exception of either side is rethrown after both finished; the thread keeps working") {
    bool here_ran = false;
    CHECK_THROWS_WITH(side.run_beside([&] { here_ran = true; }, [] { throw std::runtime_error("job failed"); }),
                      "job failed");
    CHECK(here_ran);
    bool job_ran = false;
    CHECK_THROWS_WITH(side.run_beside([] { throw std::runtime_error("caller failed"); }, [&] { job_ran = true; }),
                      "caller failed");
    CHECK(job_ran);
    int value = 0;
    side.run_beside([] {}, [&] { value = 7; });
    CHECK(value == 7);
  }
}

TEST_CASE("JobsAhead: every job once, in the consumer's order, errors rethrown, cancel stops", "[core][parallel]") {
  dnd::SideThread side;
  SECTION("the consumer sees each result once it waited for it; each job ran exactly once") {
    const int64_t count = 200;
    std::vector<int64_t> results(count, -1);
    std::vector<std::atomic<int>> runs(count);
    dnd::JobsAhead jobs(count, [&](int64_t i) {
      runs[static_cast<size_t>(i)]++;
      results[static_cast<size_t>(i)] = i * i;
    });
    int64_t sum = 0;
    side.run_beside(
        [&] {
          for (int64_t i = 0; i < count; ++i) {
            jobs.wait_for(i);
            sum += results[static_cast<size_t>(i)];
          }
        },
        [&] { jobs.take_all(); });
    CHECK(sum == (count - 1) * count * (2 * count - 1) / 6);  // sum of i^2 for i < count
    for (const auto& r : runs) CHECK(r.load() == 1);
  }
  SECTION("a job's exception reaches the consumer that waits; no job starts after it") {
    std::atomic<int64_t> started{0};
    dnd::JobsAhead jobs(50, [&](int64_t i) {
      started++;
      if (i == 3) throw std::runtime_error("job 3 failed");
    });
    jobs.take_all();  // on this thread: stops taking after job 3
    CHECK(started.load() == 4);
    CHECK_THROWS_WITH(jobs.wait_for(0), "job 3 failed");
    CHECK_THROWS_WITH(jobs.wait_for(10), "job 3 failed");
  }
  SECTION("after cancel no job is taken; waiting for an untaken one is an error, not a hang") {
    int64_t ran = 0;
    dnd::JobsAhead jobs(5, [&](int64_t) { ran++; });
    jobs.wait_for(0);
    CHECK(ran == 1);
    jobs.cancel();
    jobs.take_all();
    CHECK(ran == 1);
    CHECK_THROWS_AS(jobs.wait_for(2), std::logic_error);
    CHECK_THROWS_AS(jobs.wait_for(5), std::out_of_range);
    CHECK_THROWS_AS(dnd::JobsAhead(-1, [](int64_t) {}), std::invalid_argument);
  }
}
