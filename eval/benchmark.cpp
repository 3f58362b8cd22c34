#include "eval/benchmark.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <functional>

#include "models/diffusion_update.h"
#include "src/core/check.h"
#include "src/core/rng.h"

namespace dnd::eval {
namespace {

BenchResult time_calls(const std::string& name, const std::function<void()>& fn, double min_seconds) {
  for (int i = 0; i < 3; ++i) fn();  // warm-up: allocator pools, oneDNN primitives
  std::vector<double> ms;
  const auto start = std::chrono::steady_clock::now();
  while (ms.size() < 5 ||
         std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() < min_seconds) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return {name, ms[ms.size() / 2], ms.front(), static_cast<int64_t>(ms.size())};
}

}  // namespace

std::vector<BenchResult> run_benchmarks(const Config& config, const std::string& what, double min_seconds) {
  const std::vector<std::string> names{"unet_forward_b1", "update_sample_b1", "train_step"};
  DND_CHECK(what == "all" || std::find(names.begin(), names.end(), what) != names.end(),
            "unknown benchmark '", what, "': use all, unet_forward_b1, update_sample_b1 or train_step");
  auto wanted = [&](const std::string& n) { return what == "all" || what == n; };
  const torch::Device device(config.runtime.device);
  seed_torch(config.seed);
  models::DiffusionUpdate update(config.model.unet, config.diffusion);
  update->to(device);
  at::Generator generator = make_cpu_generator(config.seed);
  const auto& u = config.model.unet;
  const int64_t horizon = config.diffusion.horizon;
  auto sync = [&]() {
    if (device.is_cuda()) torch::cuda::synchronize();
  };
  std::vector<BenchResult> results;

  if (wanted("unet_forward_b1") || wanted("update_sample_b1")) {
    update->eval();
    torch::InferenceMode inference;
    const auto sample = torch::randn({1, horizon, u.input_dim}, generator).to(device);
    const auto cond = torch::randn({1, u.global_cond_dim}, generator).to(device);
    const auto k = torch::full({1}, config.diffusion.num_steps - 1,
                               torch::TensorOptions().dtype(torch::kInt64).device(device));
    if (wanted("unet_forward_b1")) {
      results.push_back(time_calls(
          "unet_forward_b1",
          [&] {
            update->unet->forward(sample, k, cond);
            sync();
          },
          min_seconds));
    }
    if (wanted("update_sample_b1")) {
      results.push_back(time_calls(
          "update_sample_b1",
          [&] {
            update->sample(cond, generator);
            sync();
          },
          min_seconds));
    }
  }
  if (wanted("train_step")) {
    update->train();
    const int64_t batch = config.train.batch_size;
    torch::optim::AdamW optimizer(update->parameters(), torch::optim::AdamWOptions(config.optim.lr));
    const auto x0 = (torch::rand({batch, horizon, u.input_dim}, generator) * 2 - 1).to(device);
    const auto cond = torch::randn({batch, u.global_cond_dim}, generator).to(device);
    results.push_back(time_calls(
        "train_step",
        [&] {
          optimizer.zero_grad();
          update->loss(x0, cond, generator).backward();
          optimizer.step();
          sync();
        },
        min_seconds));
  }
  return results;
}

std::string bench_json(const std::vector<BenchResult>& results, const std::string& runtime) {
  std::string out = fmt::format("{{\"runtime\": \"{}\", \"results\": [", runtime);
  for (size_t i = 0; i < results.size(); ++i) {
    const auto& r = results[i];
    out += fmt::format("{}{{\"name\": \"{}\", \"median_ms\": {:.4f}, \"min_ms\": {:.4f}, \"calls\": {}}}",
                       i ? ", " : "", r.name, r.median_ms, r.min_ms, r.calls);
  }
  return out + "]}\n";
}

}  // namespace dnd::eval
