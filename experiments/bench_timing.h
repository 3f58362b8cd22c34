// Timing helpers of dnd bench (experiments/benchmark.cpp, experiments/disk_benchmark.cpp).
#pragma once

#include <ATen/record_function.h>

#include <algorithm>
#include <chrono>
#include <functional>
#include <string>
#include <vector>

#include "experiments/benchmark.h"

namespace dnd::experiments {

// Calls `fn` `warmup` times (allocator pools, oneDNN primitives), then at least `min_calls` times and for at
// least `min_seconds`; the median and the fastest call, in ms. Under `dnd bench --profile` every call is
// recorded inside a scope named after the row.
inline BenchResult time_calls(const std::string& name, const std::function<void()>& fn, double min_seconds,
                              int warmup = 3, size_t min_calls = 5) {
  const auto call = [&] {
    RECORD_USER_SCOPE(name);
    fn();
  };
  for (int i = 0; i < warmup; ++i) call();
  std::vector<double> ms;
  const auto start = std::chrono::steady_clock::now();
  while (ms.size() < min_calls ||
         std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() < min_seconds) {
    const auto t0 = std::chrono::steady_clock::now();
    call();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  BenchResult result;
  result.name = name;
  result.median_ms = ms[ms.size() / 2];
  result.min_ms = ms.front();
  result.calls = static_cast<int64_t>(ms.size());
  return result;
}

}  // namespace dnd::experiments
