#include "experiments/kitti_benchmark.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include "experiments/bench_timing.h"
#include "src/core/rng.h"
#include "src/filters/kitti_methods.h"

namespace dnd::experiments {
namespace {

BenchResult filter_row(const std::string& name, const Config& config, double min_seconds) {
  const auto& d = config.kitti.data;
  seed_torch(config.seed);
  auto model = filters::make_kitti_model(config);
  model->to(torch::Device(config.runtime.device));
  auto filter = filters::make_kitti_filter(name, model, config, config.seed);
  const auto observation = torch::rand({1, 6, d.image_height, d.image_width}) * 255;
  const auto initial = torch::tensor({{0.0f, 0.0f, 0.0f, 8.0f, 0.1f}});
  int64_t steps = 0;
  torch::NoGradGuard no_grad;
  auto row = time_calls(
      fmt::format("kitti_filter_step_b1_{}", name),
      [&] {
        if (steps++ % 20 == 0) filter->reset(initial);
        filter->step(observation);
      },
      min_seconds);
  row.filter_step = true;
  return row;
}

}  // namespace

std::vector<BenchResult> kitti_benchmarks(const Config& config, double min_seconds) {
  std::vector<BenchResult> out;
  for (const auto& method : filters::kitti_methods()) {
    // Each method in the last stage it trains in (DnD: the config's stage where DnD trains in it).
    int64_t stage = 3;
    const int64_t own = config.train.stage;
    if (own <= 3 && method.stage_loss[static_cast<size_t>(own)] != filters::KittiLoss::kNone) stage = own;
    const auto c = parse_config(
        to_yaml(config), "bench",
        {std::string("kitti.method=") + name_of(method.method), "train.stage=" + std::to_string(stage)});
    out.push_back(filter_row(name_of(method.method), c, min_seconds));
  }
  out.push_back(filter_row("sensor", config, min_seconds));  // the CNN's velocity head alone
  return out;
}

}  // namespace dnd::experiments
