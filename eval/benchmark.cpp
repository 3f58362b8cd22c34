#include "eval/benchmark.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>

#include "datasets/disk_dataset.h"
#include "models/heatmap_fusion.h"
#include "models/diffusion_update.h"
#include "models/disk_model.h"
#include "src/core/check.h"
#include "src/core/rng.h"
#include "models/kitti_model.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/dnd_disk_filter.h"
#include "src/filters/registry.h"
#include "train/disk_task.h"

namespace dnd::eval {
namespace {

BenchResult time_calls(const std::string& name, const std::function<void()>& fn, double min_seconds,
                       int warmup = 3, size_t min_calls = 5) {
  for (int i = 0; i < warmup; ++i) fn();  // warm-up: allocator pools, oneDNN primitives
  std::vector<double> ms;
  const auto start = std::chrono::steady_clock::now();
  while (ms.size() < min_calls ||
         std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() < min_seconds) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return {name, ms[ms.size() / 2], ms.front(), static_cast<int64_t>(ms.size())};
}

// Peak resident memory of this process (VmHWM), MiB.
double peak_rss_mib() {
  std::ifstream status("/proc/self/status");
  for (std::string line; std::getline(status, line);) {
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return 0;
}

std::vector<BenchResult> disk_benchmarks(const Config& config, double min_seconds) {
  const torch::Device device(config.runtime.device);
  seed_torch(config.seed);
  models::DiskModel model(config);
  model->to(device);
  model->eval();
  torch::InferenceMode inference;
  at::Generator generator = make_cpu_generator(config.seed);
  const int64_t size = config.disk.generator.image_size, t0 = datasets::first_sample_time(config.disk.data);
  filters::DiskDndFilter filter(model, config, generator);
  const auto frame = torch::randint(0, 256, {1, 3, size, size}, generator, torch::kUInt8);
  const float centre = static_cast<float>(size) / 2;
  filter.reset(torch::tensor({{centre, centre, 0.0f, 0.0f}}));
  for (int64_t t = 0; t < t0; ++t) filter.step(frame);  // fill the context window
  std::vector<BenchResult> out;
  // The online filter at batch 1: one new frame encoded, the heatmap token, ViNT's transformer, K U-Net
  // calls.
  out.push_back(time_calls(
      fmt::format("filter_step_b1_k{}", config.diffusion.num_steps), [&] { filter.step(frame); },
      min_seconds));
  // The same with the heatmap encoded on a side thread (only at one intra-op thread, see DiskDndFilter).
  filters::DiskDndFilter beside(model, config, make_cpu_generator(config.seed), /*encode_beside=*/true);
  if (beside.encodes_beside()) {
    beside.reset(torch::tensor({{centre, centre, 0.0f, 0.0f}}));
    for (int64_t t = 0; t < t0; ++t) beside.step(frame);
    out.push_back(time_calls(
        fmt::format("filter_step_b1_k{}_beside", config.diffusion.num_steps), [&] { beside.step(frame); },
        min_seconds));
  }
  // Throughput over a recorded sequence of 60 frames, frame t + 1 encoded beside step t (run_pipelined):
  // the time per frame.
  const auto pipelined = [&](const std::string& name, std::shared_ptr<filters::HeatmapTokenTable> table) {
    const int64_t frames = 60;
    const auto sequence = frame.unsqueeze(0).expand({frames, 1, 3, size, size}).contiguous();
    filters::DiskDndFilter piped(model, config, make_cpu_generator(config.seed));
    if (table) piped.use_heatmap_table(table);
    auto r = time_calls(name, [&] { piped.run_pipelined(sequence, torch::tensor({{centre, centre, 0.0f, 0.0f}})); },
                        min_seconds, 1, 3);
    r.median_ms /= frames;
    r.min_ms /= frames;
    return r;
  };
  out.push_back(pipelined(fmt::format("filter_pipelined_b1_k{}", config.diffusion.num_steps), nullptr));
  if (config.disk.method == "dnd") {
    // The reference's way of stepping (the official Python filter): every step re-encodes the C + 1 context
    // frames and the heatmap, runs ViNT's transformer and calls the U-Net module K times.
    const int64_t frames_per_step = config.disk.data.context_frames + 1;
    const auto prior = torch::tensor({{centre, centre}}).to(device);
    const auto images = datasets::normalize_images(frame, config.disk.data).to(device).expand(
        {frames_per_step, 3, size, size});
    const auto heat = datasets::normalize_images(prior_heatmap(config, prior, filters::HeatmapKind::kBinary),
                                                 config.disk.data);
    const auto all = config.disk.use_prediction ? torch::cat({images, heat}) : images.contiguous();
    out.push_back(time_calls(
        fmt::format("reference_step_b1_k{}", config.diffusion.num_steps),
        [&] {
          const auto tokens = model->vision_encoder->encode_images(all).unsqueeze(0);
          model->update->sample(filters::disk_condition(model, config, tokens, prior), generator);
        },
        min_seconds));
  }
  if (config.disk.use_prediction) {
    // The heatmap's token looked up in the table of every heatmap (built once per checkpoint).
    auto table = std::make_shared<filters::HeatmapTokenTable>(filters::HeatmapTokenTable::build(model, config));
    out.push_back({"heatmap_token_table_build", table->build_seconds() * 1000, table->build_seconds() * 1000, 1});
    filters::DiskDndFilter tabled(model, config, make_cpu_generator(config.seed));
    tabled.use_heatmap_table(table);
    tabled.reset(torch::tensor({{centre, centre, 0.0f, 0.0f}}));
    for (int64_t t = 0; t < t0; ++t) tabled.step(frame);
    out.push_back(time_calls(
        fmt::format("filter_step_b1_k{}_table", config.diffusion.num_steps), [&] { tabled.step(frame); },
        min_seconds));
    const auto prior = torch::tensor({{centre, centre}});
    out.push_back(time_calls("heatmap_token_lookup_b1", [&] { table->lookup(prior); }, min_seconds));
    out.push_back(pipelined(fmt::format("filter_pipelined_b1_k{}_table", config.diffusion.num_steps), table));
  }
  const auto normalized = datasets::normalize_images(frame, config.disk.data).to(device);
  out.push_back(time_calls(
      "sensor_encode_image_b1", [&] { model->vision_encoder->encode_images(normalized); }, min_seconds));
  const auto pair = torch::cat({normalized, normalized});
  out.push_back(time_calls(
      "sensor_encode_frame_and_heatmap_b1", [&] { model->vision_encoder->encode_images(pair); },
      min_seconds));
  const auto tokens =
      torch::randn({1, model->vision_encoder->num_tokens(), config.model.vint.encoding_size}).to(device);
  out.push_back(time_calls(
      "sensor_aggregate_b1", [&] { model->vision_encoder->aggregate(tokens); }, min_seconds));
  const auto sample = torch::randn({1, config.diffusion.horizon, 2}).to(device);
  const auto cond = torch::randn({1, config.model.unet.global_cond_dim}).to(device);
  const auto unet = model->update->inference();  // the filter's form of the U-Net
  const auto film = unet.condition(cond);
  out.push_back(time_calls(
      "unet_call_b1", [&] { unet.forward(sample, 0, film); }, min_seconds));
  if (std::filesystem::exists(std::filesystem::path(config.disk.data.dir) / "train" / "manifest.yaml")) {
    // Data loading and training throughput need the generated train split; each call is one trajectory.
    const datasets::DiskSequenceReader reader(config.disk.data.dir, "train");
    int64_t next = 0;
    out.push_back(time_calls(
        "data_load_trajectory", [&] { reader.load(next++ % reader.size()); }, min_seconds));
    for (const int64_t stage : {int64_t{1}, int64_t{3}}) {
      c10::InferenceMode enable_grad(
          false);  // training needs autograd inside this benchmark's inference scope
      const Config c = parse_config(to_yaml(config), "bench", {fmt::format("train.stage={}", stage)});
      train::DiskTask task(c);
      task.start_at(0);
      task.model().train();
      torch::optim::AdamW optimizer(task.model().parameters(), torch::optim::AdamWOptions(c.optim.lr));
      out.push_back(time_calls(
          fmt::format("train_step_stage{}", stage),
          [&] {
            optimizer.zero_grad();
            task.loss(generator).backward();
            optimizer.step();
          },
          min_seconds));
    }
  }
  const auto centres = torch::tensor({{centre, centre}}).to(device);
  out.push_back(time_calls(
      "heatmap_b1",
      [&] {
        datasets::normalize_images(models::binary_heatmap(centres, size, config.disk.data.heatmap_radius),
                                   config.disk.data);
      },
      min_seconds));
  return out;
}

// The paper's claim that stagewise training is 20x faster than end-to-end training: one optimiser step on
// the same trajectory with teacher forcing (stage 2, parallel over its samples) and with backpropagation
// through the whole trajectory (stage 3 with one window of T - t0 steps), and the epoch of the train split
// each implies.
std::vector<BenchResult> training_epoch_benchmarks(const Config& config, double min_seconds) {
  const auto manifest = std::filesystem::path(config.disk.data.dir) / "train" / "manifest.yaml";
  DND_CHECK(std::filesystem::exists(manifest), "bench --what training needs the train split at ",
            config.disk.data.dir, ": run dnd generate-disks on the same config first");
  const datasets::DiskSequenceReader reader(config.disk.data.dir, "train");
  const int64_t whole = reader.frames() - datasets::first_sample_time(config.disk.data);
  at::Generator generator = make_cpu_generator(config.seed);
  std::vector<BenchResult> out;
  for (const bool bptt : {false, true}) {
    const Config c = parse_config(to_yaml(config), "bench",
                                  bptt ? std::vector<std::string>{"train.stage=3", fmt::format("train.bptt_window={}", whole),
                                                                  "train.bptt_windows=1"}
                                       : std::vector<std::string>{"train.stage=2"});
    train::DiskTask task(c);
    task.start_at(0);
    task.model().train();
    torch::optim::AdamW optimizer(task.model().parameters(), torch::optim::AdamWOptions(c.optim.lr));
    const std::string name = bptt ? "bptt_whole_trajectory" : "teacher_forcing";
    auto step = time_calls(
        "train_trajectory_" + name,
        [&] {
          optimizer.zero_grad();
          task.loss(generator).backward();
          optimizer.step();
        },
        min_seconds, 1, 3);
    out.push_back(step);
    out.push_back({"train_epoch_" + name, step.median_ms * static_cast<double>(reader.size()),
                   step.min_ms * static_cast<double>(reader.size()), reader.size()});
  }
  return out;
}

// One step at batch 1 of every KITTI filter (the DnD filter of the config and each baseline, freshly
// initialised: the speed does not depend on the weights), restarted every 20 steps so that the smoother,
// whose step solves the window so far, is timed over windows of up to 20 samples.
std::vector<BenchResult> kitti_benchmarks(const Config& config, double min_seconds) {
  std::vector<BenchResult> out;
  const auto& d = config.kitti.data;
  for (const auto& method : filters::filter_names("kitti")) {
    if (method == "dead_reckoning") continue;
    const bool baseline = method != "dnd" && method != "sensor";
    const auto c = parse_config(to_yaml(config), "bench",
                                {"kitti.method=" + (baseline ? method : std::string("dnd")),
                                 baseline ? "train.stage=3" : "train.stage=" + std::to_string(config.train.stage)});
    seed_torch(c.seed);
    models::KittiModel model(c);
    model->to(torch::Device(c.runtime.device));
    auto filter = filters::make_kitti_filter(method, model, c, c.seed);
    const auto observation = torch::rand({1, 6, d.image_height, d.image_width}) * 255;
    const auto initial = torch::tensor({{0.0f, 0.0f, 0.0f, 8.0f, 0.1f}});
    int64_t steps = 0;
    torch::NoGradGuard no_grad;
    out.push_back(time_calls(fmt::format("kitti_filter_step_b1_{}", method), [&] {
      if (steps++ % 20 == 0) filter->reset(initial);
      filter->step(observation);
    }, min_seconds));
  }
  return out;
}

}  // namespace

std::vector<BenchResult> run_benchmarks(const Config& config, const std::string& what, double min_seconds) {
  if (what == "training") {
    DND_CHECK(config.task == "disk", "bench --what training is for the disk task");
    return training_epoch_benchmarks(config, min_seconds);
  }
  if ((config.task == "disk" || config.task == "kitti") && (what == "all" || what == "filter")) {
    auto results = config.task == "disk" ? disk_benchmarks(config, min_seconds) : kitti_benchmarks(config, min_seconds);
    if (what == "filter") return results;
    auto rest = run_benchmarks(parse_config(to_yaml(config), "bench", {"task=toy", "model.unet.input_dim=2"}),
                               "all", min_seconds);
    results.insert(results.end(), rest.begin(), rest.end());
    return results;
  }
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
  nlohmann::json json{{"runtime", runtime}, {"peak_rss_mib", peak_rss_mib()}, {"results", nlohmann::json::array()}};
  for (const auto& r : results) {
    json["results"].push_back({{"name", r.name}, {"median_ms", r.median_ms}, {"min_ms", r.min_ms}, {"calls", r.calls}});
  }
  return json.dump(2) + "\n";
}

}  // namespace dnd::eval
