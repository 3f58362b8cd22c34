#include "tests/test_support.h"

#include <ATen/core/grad_mode.h>
#include <torch/torch.h>

#include <atomic>
#include <chrono>
#include <stdexcept>
#include <thread>
#include <utility>
#include <vector>

#include "src/core/core_team.h"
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
  SECTION("the job runs with the caller's intra-op thread count, not OpenMP's default for a new thread") {
    const int before = at::get_num_threads();
    for (const int threads : {1, 2}) {
      at::set_num_threads(threads);
      int seen = 0;
      side.run_beside([] {}, [&] { seen = at::get_num_threads(); });
      CHECK(seen == threads);
    }
    at::set_num_threads(before);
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

TEST_CASE("JobsAhead: every job once, in the consumer's order, in groups, errors rethrown, cancel stops",
          "[core][parallel]") {
  dnd::SideThread side;
  SECTION("the consumer sees each result once it waited for it; each job ran exactly once, groups <= per_take") {
    const int64_t count = 200, per_take = 3;
    std::vector<int64_t> results(count, -1);
    std::vector<std::atomic<int>> runs(count);
    std::atomic<int64_t> calls{0}, oversized{0};
    dnd::JobsAhead jobs(count, [&](int64_t first, int64_t size) {
      calls++;
      if (size < 1 || size > per_take) oversized++;
      for (int64_t i = first; i < first + size; ++i) {
        runs[static_cast<size_t>(i)]++;
        results[static_cast<size_t>(i)] = i * i;
      }
    });
    int64_t sum = 0;
    side.run_beside(
        [&] {
          for (int64_t i = 0; i < count; ++i) {
            jobs.wait_for(i);
            sum += results[static_cast<size_t>(i)];
          }
        },
        [&] { jobs.take_all(per_take); });
    CHECK(sum == (count - 1) * count * (2 * count - 1) / 6);  // sum of i^2 for i < count
    for (const auto& r : runs) CHECK(r.load() == 1);
    CHECK(oversized.load() == 0);
    CHECK(calls.load() >= count / per_take);
  }
  SECTION("one taker alone takes full groups, the last one shorter") {
    std::vector<std::pair<int64_t, int64_t>> groups;
    dnd::JobsAhead jobs(10, [&](int64_t first, int64_t size) { groups.emplace_back(first, size); });
    jobs.take_all(4);
    CHECK(groups == std::vector<std::pair<int64_t, int64_t>>{{0, 4}, {4, 4}, {8, 2}});
    CHECK_THROWS_AS(jobs.take_all(0), std::invalid_argument);
  }
  SECTION("a job's exception reaches the consumer that waits; no job starts after it") {
    std::atomic<int64_t> started{0};
    dnd::JobsAhead jobs(50, [&](int64_t first, int64_t) {
      started++;
      if (first == 3) throw std::runtime_error("job 3 failed");
    });
    jobs.take_all();  // on this thread: stops taking after job 3
    CHECK(started.load() == 4);
    CHECK_THROWS_WITH(jobs.wait_for(0), "job 3 failed");
    CHECK_THROWS_WITH(jobs.wait_for(10), "job 3 failed");
  }
  SECTION("after cancel no job is taken; waiting for an untaken one is an error, not a hang") {
    int64_t ran = 0;
    dnd::JobsAhead jobs(5, [&](int64_t, int64_t size) { ran += size; });
    jobs.wait_for(0);
    CHECK(ran == 1);
    jobs.cancel();
    jobs.take_all();
    CHECK(ran == 1);
    CHECK_THROWS_AS(jobs.wait_for(2), std::logic_error);
    CHECK_THROWS_AS(jobs.wait_for(5), std::out_of_range);
    CHECK_THROWS_AS(dnd::JobsAhead(-1, [](int64_t, int64_t) {}), std::invalid_argument);
  }
}

TEST_CASE("CoreTeam: every rank runs the job, barriers order their writes, errors unwind every rank",
          "[core][parallel]") {
  SECTION("each rank on its own thread; after a barrier each sees what the others wrote before it") {
    for (const int size : {1, 2, 3}) {
      dnd::CoreTeam team(size, /*spin_microseconds=*/50);
      std::vector<int> written(static_cast<size_t>(size)), sums(static_cast<size_t>(size));
      std::vector<std::thread::id> threads(static_cast<size_t>(size));
      for (int round = 1; round <= 200; ++round) {
        team.run([&](int rank) {
          threads[static_cast<size_t>(rank)] = std::this_thread::get_id();
          written[static_cast<size_t>(rank)] = round * (rank + 1);
          team.barrier();
          int sum = 0;
          for (const int w : written) sum += w;
          sums[static_cast<size_t>(rank)] = sum;
          team.barrier();  // nobody writes the next round's values before every rank has summed
        });
        const int expected = round * size * (size + 1) / 2;
        for (const int sum : sums) REQUIRE(sum == expected);
        if (round == 100) std::this_thread::sleep_for(std::chrono::milliseconds(5));  // the partners sleep
      }
      CHECK(threads[0] == std::this_thread::get_id());
      for (int r = 1; r < size; ++r) CHECK(threads[static_cast<size_t>(r)] != threads[0]);
    }
  }
  SECTION("a rank's exception is rethrown; the ranks waiting at a barrier stop waiting; the team goes on") {
    dnd::CoreTeam team(2);
    std::atomic<int> passed{0};
    for (const int thrower : {0, 1}) {
      CHECK_THROWS_WITH(team.run([&](int rank) {
                          if (rank == thrower) throw std::runtime_error("rank failed");
                          team.barrier();
                          ++passed;
                        }),
                        "rank failed");
    }
    CHECK(passed == 0);
    team.run([&](int) {
      team.barrier();
      ++passed;
    });
    CHECK(passed == 2);
    // Inside a job no team is current, so a kernel there runs alone instead of starting a job of its own.
    const dnd::CoreTeam::Use use(&team);
    std::atomic<int> with_team{0};
    team.run([&](int) { with_team += dnd::CoreTeam::current() != nullptr; });
    CHECK(with_team == 0);
    CHECK(dnd::CoreTeam::current() == &team);
    CHECK_THROWS_WITH(dnd::CoreTeam(0), Catch::Contains("size must be >= 1"));
  }
}
