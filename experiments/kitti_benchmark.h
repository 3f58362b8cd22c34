// `dnd bench CONFIG --what filter` for the KITTI task: one step at batch 1 of every KITTI filter
// (kitti_filter_step_b1_<name>: each method of src/filters/kitti_methods.h and the sensor alone), freshly
// initialised (the speed does not depend on the weights), restarted every 20 steps so that the smoother,
// whose step solves the window so far, is timed over windows of up to 20 samples.
#pragma once

#include <vector>

#include "experiments/benchmark.h"
#include "src/core/config.h"

namespace dnd::experiments {

std::vector<BenchResult> kitti_benchmarks(const Config& config, double min_seconds);

}  // namespace dnd::experiments
