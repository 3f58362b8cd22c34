#include "tests/test_support.h"

#include <ATen/core/grad_mode.h>
#include <torch/torch.h>

#include <stdexcept>
#include <thread>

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
