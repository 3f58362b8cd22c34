// The disk task's rows of dnd bench (listed in experiments/benchmark.h).
#pragma once

#include <vector>

#include "experiments/benchmark.h"
#include "src/core/config.h"

namespace dnd::experiments {

// The filter at batch 1 at K = 5, 10 and the config's K, its parts, the heatmap token table, data loading and
// training steps of stages 1, 2 and 3 (the last two need the generated train split).
std::vector<BenchResult> disk_benchmarks(const Config& config, double min_seconds);

// The image encoder on one image and on a frame-and-heatmap pair, and the transformer (what = "sensor").
std::vector<BenchResult> disk_sensor_benchmarks(const Config& config, double min_seconds);

// Data loading and the training steps of stages 1, 2 and 3 alone (what = "train_steps"; needs the train split).
std::vector<BenchResult> disk_training_benchmarks(const Config& config, double min_seconds);

// The stagewise-versus-end-to-end comparison (what = "training").
std::vector<BenchResult> training_epoch_benchmarks(const Config& config, double min_seconds);

}  // namespace dnd::experiments
