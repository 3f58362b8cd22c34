// Runs fn(i) for i = 0..count-1 on `workers` threads (0 = all cores), each thread taking the next index.
// The first exception stops the handing out of indices and is rethrown as dnd::Error after all threads end.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <exception>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "src/core/check.h"

namespace dnd {

template <class Fn>
void parallel_for_index(int64_t count, int64_t workers, Fn&& fn) {
  const int64_t threads = std::max<int64_t>(
      1, std::min(count, workers > 0 ? workers : static_cast<int64_t>(std::thread::hardware_concurrency())));
  std::atomic<int64_t> next{0};
  std::mutex error_mutex;
  std::string error;
  auto work = [&]() {
    for (int64_t i = next++; i < count; i = next++) {
      try {
        fn(i);
      } catch (const std::exception& e) {
        std::lock_guard<std::mutex> lock(error_mutex);
        if (error.empty()) error = e.what();
        next = count;
      }
    }
  };
  std::vector<std::thread> pool;
  for (int64_t t = 0; t < threads; ++t) pool.emplace_back(work);
  for (auto& t : pool) t.join();
  DND_CHECK(error.empty(), error);
}

}  // namespace dnd
