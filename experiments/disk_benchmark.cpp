#include "experiments/disk_benchmark.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <filesystem>
#include <memory>
#include <set>

#include "datasets/disk_dataset.h"
#include "experiments/bench_timing.h"
#include "experiments/bench_work.h"
#include "models/disk_model.h"
#include "models/heatmap_fusion.h"
#include "src/core/check.h"
#include "src/core/core_team.h"
#include "src/core/ema.h"
#include "src/core/fused_updates.h"
#include "src/core/rng.h"
#include "src/core/runtime.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/disk_dnd_filter.h"
#include "src/filters/disk_methods.h"
#include "train/disk_task.h"

namespace dnd::experiments {
namespace {

bool has_train_split(const Config& config) {
  return std::filesystem::exists(std::filesystem::path(config.disk.data.dir) / "train" / "manifest.yaml");
}

Config with_overrides(const Config& config, const std::vector<std::string>& overrides) {
  return parse_config(to_yaml(config), "bench", overrides);
}

// Whether the `_team` rows run: on the CPU where LibTorch has one intra-op thread (the team adds the second
// core; with two LibTorch threads both would compete for it).
bool team_rows_apply(const torch::Device& device) { return device.is_cpu() && at::get_num_threads() == 1; }

// The model of the config, initialised from its seed (so every call gives the same weights), in eval mode.
models::DiskModel seeded_eval_model(const Config& config) {
  seed_torch(config.seed);
  auto model = filters::make_disk_model(config);
  model->to(torch::Device(config.runtime.device));
  model->eval();
  return model;
}

// The filter rows at the config's K (named _kK): the latency step, with the heatmap beside the frame and
// from the table, the pipelined throughput with and without the table, and the reference's way of stepping.
// `table` was built for the same encoder weights (same seed, same image settings).
void filter_rows(const Config& config, const std::shared_ptr<filters::HeatmapTokenTable>& table,
                 double min_seconds, std::vector<BenchResult>& out) {
  const torch::Device device(config.runtime.device);
  auto model = seeded_eval_model(config);
  torch::InferenceMode inference;
  at::Generator generator = make_cpu_generator(config.seed);
  const int64_t size = config.disk.generator.image_size, t0 = datasets::first_sample_time(config.disk.data);
  const int64_t k = config.diffusion.num_steps;
  const size_t first_row = out.size();
  const auto frame = torch::randint(0, 256, {1, 3, size, size}, generator, torch::kUInt8);
  const float centre = static_cast<float>(size) / 2;
  const auto initial = torch::tensor({{centre, centre, 0.0f, 0.0f}});
  // A filter past its first t0 frames (the context window full), stepped once per call.
  const auto step_row = [&](const std::string& name, filters::DiskDndFilter& filter) {
    filter.reset(initial);
    for (int64_t t = 0; t < t0; ++t) filter.step(frame);
    out.push_back(time_calls(name, [&] { filter.step(frame); }, min_seconds));
  };
  filters::DiskDndFilter plain(model, config, generator);
  step_row(fmt::format("filter_step_b1_k{}", k), plain);
  filters::DiskDndFilter beside(model, config, make_cpu_generator(config.seed), /*encode_beside=*/true);
  if (beside.encodes_beside()) step_row(fmt::format("filter_step_b1_k{}_beside", k), beside);
  if (table) {
    filters::DiskDndFilter tabled(model, config, make_cpu_generator(config.seed));
    tabled.use_heatmap_table(table);
    step_row(fmt::format("filter_step_b1_k{}_table", k), tabled);
    if (model->update && team_rows_apply(device)) {
      // The same on two cores: the U-Net's calls and the encoder's shared kernels on a CoreTeam.
      filters::DiskDndFilter teamed(model, config, make_cpu_generator(config.seed));
      teamed.use_heatmap_table(table);
      teamed.use_core_team(std::make_shared<CoreTeam>(2));
      step_row(fmt::format("filter_step_b1_k{}_table_team", k), teamed);
    }
  }
  // Throughput over a recorded sequence of the preset's length (disk.generator.frames) encoded ahead on both
  // threads (run_pipelined, up to `frames_per_call` frames per encoder call on the side thread): the time per
  // frame.
  const auto pipelined = [&](const std::string& name, const std::shared_ptr<filters::HeatmapTokenTable>& with,
                             int64_t frames_per_call = filters::DiskDndFilter::kFramesPerEncoderCall) {
    const int64_t frames = config.disk.generator.frames;
    const auto sequence = frame.unsqueeze(0).expand({frames, 1, 3, size, size}).contiguous();
    filters::DiskDndFilter piped(model, config, make_cpu_generator(config.seed));
    if (with) piped.use_heatmap_table(with);
    auto r = time_calls(name, [&] { piped.run_pipelined(sequence, initial, frames_per_call); }, min_seconds, 1, 3);
    r.median_ms /= frames;
    r.min_ms /= frames;
    out.push_back(r);
  };
  pipelined(fmt::format("filter_pipelined_b1_k{}", k), nullptr);
  if (table) {
    pipelined(fmt::format("filter_pipelined_b1_k{}_table", k), table);
    pipelined(fmt::format("filter_pipelined_b1_k{}_table_single_frames", k), table, 1);
  }
  if (model->update) {
    // The reference's way of stepping (the official Python filter): every step re-encodes the C + 1 context
    // frames and the heatmap with the encoder's modules as the official network runs them (default layout,
    // LibTorch's GroupNorm and SiLU), runs ViNT's transformer as LibTorch's ops and calls the U-Net module K
    // times.
    const int64_t frames_per_step = config.disk.data.context_frames + 1;
    const auto prior = torch::tensor({{centre, centre}}).to(device);
    const auto images = datasets::normalize_images(frame, config.disk.data).to(device).expand(
        {frames_per_step, 3, size, size});
    const auto heat = datasets::normalize_images(prior_heatmap(config, prior, filters::HeatmapKind::kBinary),
                                                 config.disk.data);
    const auto all = config.disk.use_prediction ? torch::cat({images, heat}) : images.contiguous();
    model->vision_encoder->use_inference_kernels(false);
    out.push_back(time_calls(
        fmt::format("reference_step_b1_k{}", k),
        [&] {
          const auto tokens = model->vision_encoder->encode_images(all).unsqueeze(0);
          model->update->sample(filters::disk_condition(model, config, tokens, prior), generator);
        },
        min_seconds));
    model->vision_encoder->use_inference_kernels(true);
  }
  for (size_t i = first_row; i < out.size(); ++i) {
    out[i].filter_step = true;
    out[i].diffusion_steps = k;
  }
  if (model->update) {
    // The update alone: the K reverse steps (noise, U-Net call, sampler step) from a condition, as the
    // filter's step runs them; beside the K U-Net calls of `unet_call_b1` it shows what the sampler adds.
    auto unet = model->update->inference();
    const auto cond = torch::randn({1, config.model.unet.global_cond_dim}, generator).to(device);
    const auto update = [&] { model->update->estimate(unet, cond, generator); };
    out.push_back(time_calls(fmt::format("update_b1_k{}", k), update, min_seconds));
    if (team_rows_apply(device)) {
      unet.use_team(std::make_shared<CoreTeam>(2));
      out.push_back(time_calls(fmt::format("update_b1_k{}_team", k), update, min_seconds));
    }
  }
}

// The sensor's parts on the model of the config: the image encoder on one image, on the frame and heatmap
// as one batch and on a batch of 8, and the transformer over the tokens of a step.
void sensor_rows(models::DiskModel& model, const Config& config, double min_seconds, std::vector<BenchResult>& out) {
  const torch::Device device(config.runtime.device);
  torch::InferenceMode inference;
  const int64_t size = config.disk.generator.image_size;
  const auto normalized = datasets::normalize_images(
      torch::randint(0, 256, {1, 3, size, size}, torch::kUInt8), config.disk.data).to(device);
  // Each row with the work of its ATen convolutions and products (experiments/bench_work.h), counted on the
  // modules' path: the hand-written kernels (the squeeze-and-excitation's products, a CoreTeam's shares of
  // the 1x1 convolutions) do the same arithmetic.
  const auto timed_and_counted = [&](const std::string& name, const std::function<void()>& fn) {
    out.push_back(time_calls(name, fn, min_seconds));
    model->vision_encoder->use_inference_kernels(false);
    out.back().work = count_work(fn);
    model->vision_encoder->use_inference_kernels(true);
  };
  timed_and_counted("sensor_encode_image_b1", [&] { model->vision_encoder->encode_images(normalized); });
  if (team_rows_apply(device)) {
    // EfficientNet-B0's 1x1 convolutions and GroupNorms shared with a second core (models/fast/cpu_kernels.h).
    CoreTeam team(2);
    const CoreTeam::Use use(&team);
    timed_and_counted("sensor_encode_image_b1_team", [&] { model->vision_encoder->encode_images(normalized); });
  }
  const auto pair = torch::cat({normalized, normalized});
  timed_and_counted("sensor_encode_frame_and_heatmap_b1", [&] { model->vision_encoder->encode_images(pair); });
  const auto batch = normalized.expand({8, -1, -1, -1}).contiguous();
  timed_and_counted("sensor_encode_images_b8", [&] { model->vision_encoder->encode_images(batch); });
  out.back().items_per_call = 8;
  out.back().item = "images";
  const auto tokens =
      torch::randn({1, model->vision_encoder->num_tokens(), config.model.vint.encoding_size}).to(device);
  const auto aggregate = [&] { model->vision_encoder->aggregate(tokens); };
  out.push_back(time_calls("sensor_aggregate_b1", aggregate, min_seconds));
  const auto aggregate_row = out.size() - 1;
  if (team_rows_apply(device)) {
    // The few-rows products shared with a second core (models/fast/cpu_kernels.h, linear_for_inference).
    CoreTeam team(2);
    const CoreTeam::Use use(&team);
    out.push_back(time_calls("sensor_aggregate_b1_team", aggregate, min_seconds));
  }
  model->vision_encoder->use_inference_kernels(false);  // LibTorch's linear layers, as the official module
  const auto aggregate_work = count_work(aggregate);    // the few-rows kernel does the same products
  for (size_t i = aggregate_row; i < out.size(); ++i) out[i].work = aggregate_work;
  out.push_back(time_calls("sensor_aggregate_b1_modules", aggregate, min_seconds));
  out.back().work = aggregate_work;
  model->vision_encoder->use_inference_kernels(true);
}

// The parts of a step (independent of K) and the table's build, on the model of the config.
std::shared_ptr<filters::HeatmapTokenTable> part_rows(const Config& config, double min_seconds,
                                                      std::vector<BenchResult>& out) {
  const torch::Device device(config.runtime.device);
  auto model = seeded_eval_model(config);
  sensor_rows(model, config, min_seconds, out);
  torch::InferenceMode inference;
  const int64_t size = config.disk.generator.image_size;
  const float centre = static_cast<float>(size) / 2;
  const auto centres = torch::tensor({{centre, centre}}).to(device);
  const auto sample = torch::randn({1, config.diffusion.horizon, 2}).to(device);
  const auto cond = torch::randn({1, config.model.unet.global_cond_dim}).to(device);
  const auto unet = model->update->inference();  // the filter's form of the U-Net
  const auto film = unet.condition(cond);
  out.push_back(time_calls("unet_call_b1", [&] { unet.forward(sample, 0, film); }, min_seconds));
  // The snapshot's matrix-vector passes are the module's convolutions (its FiLM products are computed once
  // per update, not per call).
  const auto k = torch::zeros({1}, torch::TensorOptions().dtype(torch::kInt64).device(device));
  out.back().work = count_work([&] { model->update->unet->forward(sample, k, cond); });
  out.back().work.matmul_flops = out.back().work.matmul_bytes = 0;
  if (team_rows_apply(device)) {
    auto teamed = model->update->inference();
    teamed.use_team(std::make_shared<CoreTeam>(2));
    out.push_back(time_calls("unet_call_b1_team", [&] { teamed.forward(sample, 0, film); }, min_seconds));
  }
  // The same call with the matrices in float16 (diffusion.unet_float16_columns): half the bytes read.
  auto halved = model->update->inference();
  halved.use_float16_columns();
  out.push_back(time_calls("unet_call_b1_float16", [&] { halved.forward(sample, 0, film); }, min_seconds));
  if (team_rows_apply(device)) {
    halved.use_team(std::make_shared<CoreTeam>(2));
    out.push_back(time_calls("unet_call_b1_float16_team", [&] { halved.forward(sample, 0, film); }, min_seconds));
  }
  // The same call layer by layer (a tensor and a dispatch per layer), against the planned buffers above.
  auto layers = model->update->inference();
  layers.use_team(nullptr);
  out.push_back(time_calls("unet_call_b1_layers", [&] { layers.forward(sample, 0, film); }, min_seconds));
  out.push_back(time_calls(
      "heatmap_b1",
      [&] {
        datasets::normalize_images(models::binary_heatmap(centres, size, config.disk.data.heatmap_radius),
                                   config.disk.data);
      },
      min_seconds));
  if (!config.disk.use_prediction) return nullptr;
  // The heatmap's token looked up in the table of every heatmap (built once per checkpoint).
  auto table = std::make_shared<filters::HeatmapTokenTable>(filters::HeatmapTokenTable::build(model, config));
  BenchResult build;
  build.name = "heatmap_token_table_build";
  build.median_ms = build.min_ms = table->build_seconds() * 1000;
  build.calls = 1;
  build.items_per_call = table->images();
  build.item = "images";
  out.push_back(build);
  const auto prior = torch::tensor({{centre, centre}});
  out.push_back(time_calls("heatmap_token_lookup_b1", [&] { table->lookup(prior); }, min_seconds));
  return table;
}

// Loading one trajectory from disk, and one optimiser step (one trajectory) of stages 1, 2 and 3 with its
// samples per step and the process's peak resident memory during the step.
void training_rows(const Config& config, double min_seconds, std::vector<BenchResult>& out) {
  const datasets::DiskSequenceReader reader(config.disk.data.dir, "train");
  int64_t next = 0;
  auto load = time_calls("data_load_trajectory", [&] { reader.load(next++ % reader.size()); }, min_seconds);
  load.items_per_call = 1;
  load.item = "trajectories";
  out.push_back(load);
  const int64_t samples = reader.frames() - datasets::first_sample_time(config.disk.data);
  at::Generator generator = make_cpu_generator(config.seed);
  for (const int64_t stage : {int64_t{1}, int64_t{2}, int64_t{3}}) {
    const Config c = with_overrides(config, {fmt::format("train.stage={}", stage)});
    reset_peak_resident();
    train::DiskTask task(c);
    task.start_at(0);
    task.model().train();
    torch::optim::AdamW optimizer(task.model().parameters(), torch::optim::AdamWOptions(c.optim.lr));
    const auto step = [&] {
      optimizer.zero_grad();
      task.loss(generator, {}).backward();
      adamw_step(optimizer);
    };
    auto row = time_calls(fmt::format("train_step_stage{}", stage), step, min_seconds, 2, 3);
    row.peak_mib = peak_resident_mib();  // of the timed steps, before the counted one
    row.work = count_work(step);
    row.items_per_call =
        stage == 3 ? c.train.bptt_windows * std::min(c.train.bptt_window, samples) : samples;
    row.item = "samples";
    out.push_back(row);
  }
  // The optimiser's step and the EMA's update as the trainer makes them, over the stage-2 model's parameters
  // (fixed random gradients): the fused passes (src/core/fused_updates.h) against LibTorch's ops.
  train::DiskTask task(with_overrides(config, {"train.stage=2"}));
  auto& model = task.model();
  for (auto& p : model.parameters()) p.mutable_grad() = torch::randn_like(p) * 1e-3;
  const auto options = torch::optim::AdamWOptions(config.optim.lr).weight_decay(config.optim.weight_decay);
  torch::optim::AdamW fused(model.parameters(), options), libtorch(model.parameters(), options);
  Ema ema(config.ema, model);
  std::vector<std::pair<torch::Tensor, torch::Tensor>> averaged;  // (average, parameter), LibTorch's update
  for (const auto& p : model.named_parameters()) averaged.emplace_back(p.value().detach().clone(), p.value().detach());
  out.push_back(time_calls("optimizer_and_ema_step", [&] {
    adamw_step(fused);
    ema.update(model);
  }, min_seconds));
  out.push_back(time_calls("optimizer_and_ema_step_libtorch", [&] {
    torch::NoGradGuard no_grad;
    libtorch.step();
    for (auto& [average, p] : averaged) average.mul_(0.99).add_(p, 0.01);
  }, min_seconds));
}

}  // namespace

std::vector<BenchResult> disk_training_benchmarks(const Config& config, double min_seconds) {
  DND_CHECK(has_train_split(config), "bench --what train_steps needs the train split at ", config.disk.data.dir,
            ": run dnd generate-disks on the same config first");
  std::vector<BenchResult> out;
  training_rows(config, min_seconds, out);
  return out;
}

std::vector<BenchResult> disk_sensor_benchmarks(const Config& config, double min_seconds) {
  std::vector<BenchResult> out;
  auto model = seeded_eval_model(config);
  sensor_rows(model, config, min_seconds, out);
  return out;
}

std::vector<BenchResult> disk_benchmarks(const Config& config, double min_seconds) {
  std::vector<BenchResult> out;
  const auto table = part_rows(config, min_seconds, out);
  std::set<int64_t> ks{5, 10, config.diffusion.num_steps};
  for (const int64_t k : ks) {
    filter_rows(with_overrides(config, {fmt::format("diffusion.num_steps={}", k)}), table, min_seconds, out);
  }
  if (has_train_split(config)) training_rows(config, min_seconds, out);
  return out;
}

// The paper's claim that stagewise training is 20x faster than end-to-end training: one optimiser step on
// the same trajectory with teacher forcing (stage 2, parallel over its samples) and with backpropagation
// through the whole trajectory (stage 3 with one window of T - t0 steps), and the epoch of the train split
// each implies.
std::vector<BenchResult> training_epoch_benchmarks(const Config& config, double min_seconds) {
  DND_CHECK(has_train_split(config), "bench --what training needs the train split at ", config.disk.data.dir,
            ": run dnd generate-disks on the same config first");
  const datasets::DiskSequenceReader reader(config.disk.data.dir, "train");
  const int64_t whole = reader.frames() - datasets::first_sample_time(config.disk.data);
  at::Generator generator = make_cpu_generator(config.seed);
  std::vector<BenchResult> out;
  for (const bool bptt : {false, true}) {
    const Config c = with_overrides(config, bptt ? std::vector<std::string>{"train.stage=3",
                                                                          fmt::format("train.bptt_window={}", whole),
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
          task.loss(generator, {}).backward();
          adamw_step(optimizer);
        },
        min_seconds, 1, 3);
    out.push_back(step);
    BenchResult epoch;
    epoch.name = "train_epoch_" + name;
    epoch.median_ms = step.median_ms * static_cast<double>(reader.size());
    epoch.min_ms = step.min_ms * static_cast<double>(reader.size());
    epoch.calls = reader.size();
    out.push_back(epoch);
  }
  return out;
}

}  // namespace dnd::experiments
