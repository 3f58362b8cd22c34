#include "train/disk_task.h"

#include <ATen/Parallel.h>
#include <torch/torch.h>

#include "datasets/heatmap.h"
#include "src/core/check.h"
#include "src/core/rng.h"

namespace dnd::train {
namespace {

// Row indices of the context frames of every sample time t0..T-1: (S, C+1) int64.
torch::Tensor context_index_table(const DiskDataConfig& data, int64_t length) {
  const int64_t first = datasets::first_sample_time(data);
  std::vector<int64_t> rows;
  for (int64_t t = first; t < length; ++t) {
    for (const int64_t i : datasets::context_indices(data, t)) rows.push_back(i);
  }
  return torch::tensor(rows, torch::kInt64).view({length - first, data.context_frames + 1});
}

torch::Tensor encode_normalized(models::DndDisk& model, const Config& config, const torch::Tensor& images) {
  return model->vision_encoder->encode_images(datasets::normalize_images(images, config.disk.data));
}

// The prediction heatmap of the prior (B, 2) pixels as a (B, 3, S, S) image.
torch::Tensor prior_heatmap(const Config& config, const torch::Tensor& prior, bool soft) {
  const auto& data = config.disk.data;
  const int64_t size = config.disk.generator.image_size;
  return soft ? datasets::soft_heatmap(prior, size, data.heatmap_radius, data.soft_heatmap_edge)
              : datasets::binary_heatmap(prior, size, data.heatmap_radius);
}

// The update's condition from all tokens (B, C+2, E) and the prior (B, 2) pixels: ViNT's output, with
// disk.condition_on_prior followed by prior / position_scale.
torch::Tensor update_condition(models::DndDisk& model, const Config& config, const torch::Tensor& tokens,
                               const torch::Tensor& prior) {
  const auto features = model->vision_encoder->aggregate(tokens);
  if (!config.disk.condition_on_prior) return features;
  return torch::cat({features, prior.to(features.dtype()) / config.disk.data.position_scale}, 1);
}

// The estimate (B, 2) pixels from the tokens of the context frames (B, C+1, E) and of the heatmap (B, E)
// of the prior (B, 2); the noise prediction by `frozen` where given, else by the (differentiable) U-Net.
torch::Tensor estimate_from_tokens(models::DndDisk& model, const Config& config,
                                   const torch::Tensor& frame_tokens, const torch::Tensor& heat_token,
                                   const torch::Tensor& prior, at::Generator& generator,
                                   const models::UnetInference* frozen) {
  const auto cond =
      update_condition(model, config, torch::cat({frame_tokens, heat_token.unsqueeze(1)}, 1), prior);
  const auto sample =
      frozen ? model->update->estimate(*frozen, cond, generator) : model->update->sample(cond, generator);
  return sample.select(1, 0) * config.disk.data.position_scale;
}

}  // namespace

torch::Tensor dnd_disk_update(models::DndDisk& model, const Config& config, const torch::Tensor& frame_tokens,
                              const torch::Tensor& prior, bool soft_heatmap, at::Generator& generator) {
  const auto heat_token = encode_normalized(model, config, prior_heatmap(config, prior, soft_heatmap));
  return estimate_from_tokens(model, config, frame_tokens, heat_token, prior, generator, nullptr);
}

DiskDndFilter::DiskDndFilter(models::DndDisk model, Config config, at::Generator generator, bool encode_beside)
    : model_(std::move(model)),
      config_(std::move(config)),
      generator_(std::move(generator)),
      device_(model_->parameters().front().device()) {
  if (encode_beside && at::get_num_threads() == 1) side_ = std::make_unique<SideThread>();
}

int64_t DiskDndFilter::first_time() const {
  return datasets::first_sample_time(config_.disk.data);
}

void DiskDndFilter::reset(const torch::Tensor& initial_state) {
  DND_CHECK(initial_state.dim() == 2 && initial_state.size(1) == 4,
            "DiskDndFilter::reset: initial state must be (B, 4) = [x, y, vx, vy], got ",
            initial_state.sizes());
  model_->eval();  // once per sequence, not per step
  unet_ = std::make_unique<models::UnetInference>(model_->update->inference());
  prior_ = initial_state.slice(1, 0, 2).to(device_, torch::kFloat32);
  velocity_ = initial_state.slice(1, 2, 4).to(device_, torch::kFloat32);
  cache_.clear();
  time_ = 0;
}

torch::Tensor DiskDndFilter::context_tokens(int64_t t) {
  // cache_ holds frames t - window + 1 .. t; pick t - C*spacing, ..., t.
  std::vector<torch::Tensor> picked;
  const int64_t oldest = t - static_cast<int64_t>(cache_.size()) + 1;
  for (const int64_t i : datasets::context_indices(config_.disk.data, t)) {
    picked.push_back(cache_[static_cast<size_t>(i - oldest)]);
  }
  return torch::stack(picked, 1);
}

torch::Tensor DiskDndFilter::step(const torch::Tensor& frame) {
  DND_CHECK(prior_.defined(), "DiskDndFilter::step before reset");
  DND_CHECK(frame.dim() == 4 && frame.size(0) == prior_.size(0) && frame.size(1) == 3,
            "DiskDndFilter::step: frame must be (", prior_.size(0), ", 3, S, S), got ", frame.sizes());
  torch::NoGradGuard no_grad;
  const int64_t t = time_++, batch = prior_.size(0);
  const bool update = t >= first_time();
  // The heatmap depends only on the prior, known before the frame arrives, so the frame and the heatmap
  // go through the encoder together: in one call (one pass over its weights for both images), or side by
  // side on two threads.
  auto& encoder = model_->vision_encoder;
  const auto images = datasets::normalize_images(frame.to(device_), config_.disk.data);
  torch::Tensor frame_tokens, heat_tokens;  // (B, E)
  if (!update) {
    frame_tokens = encoder->encode_images(images);
  } else {
    const auto heat = datasets::normalize_images(prior_heatmap(config_, prior_, false), config_.disk.data);
    if (side_) {
      side_->run_beside([&] { frame_tokens = encoder->encode_images(images); },
                        [&] { heat_tokens = encoder->encode_images(heat); });
    } else {
      const auto tokens = encoder->encode_images(torch::cat({images, heat}));
      frame_tokens = tokens.narrow(0, 0, batch);
      heat_tokens = tokens.narrow(0, batch, batch);
    }
  }
  frames_encoded_ += batch;
  cache_.push_back(frame_tokens);
  const size_t window = static_cast<size_t>(first_time() + 1);
  while (cache_.size() > window) cache_.pop_front();
  if (!update) return prior_.clone();
  heatmaps_encoded_ += batch;
  const auto estimate =
      estimate_from_tokens(model_, config_, context_tokens(t), heat_tokens, prior_, generator_, unet_.get());
  prior_ = estimate + velocity_;
  return estimate;
}

torch::Tensor DiskDndFilter::run(const torch::Tensor& frames, const torch::Tensor& initial_state) {
  return run_with_priors(frames, initial_state, {});
}

torch::Tensor DiskDndFilter::run_with_priors(const torch::Tensor& frames, const torch::Tensor& initial_state,
                                             const torch::Tensor& priors) {
  DND_CHECK(frames.dim() == 5 && frames.size(2) == 3,
            "DiskDndFilter::run: frames must be (T, B, 3, S, S), got ", frames.sizes());
  DND_CHECK(!priors.defined() || priors.sizes() == torch::IntArrayRef({frames.size(0), frames.size(1), 2}),
            "DiskDndFilter::run_with_priors: priors must be (T, B, 2) = (", frames.size(0), ", ",
            frames.size(1), ", 2) like the frames, got ", priors.sizes());
  reset(initial_state);
  std::vector<torch::Tensor> estimates;
  for (int64_t t = 0; t < frames.size(0); ++t) {
    if (priors.defined() && t >= first_time()) prior_ = priors[t].to(device_, torch::kFloat32);
    auto estimate = step(frames[t]);
    if (t >= first_time()) estimates.push_back(std::move(estimate));
  }
  return torch::stack(estimates, 0);
}

torch::Tensor teacher_forcing_prior(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                    int64_t stage) {
  const auto& pos = trajectory.position;
  const int64_t length = trajectory.length();
  if (stage == 1) return pos.slice(0, first_time).clone();
  DND_CHECK(stage == 2, "teacher forcing has stages 1 and 2, got ", stage);
  const auto v = trajectory.velocity[first_time];
  const auto occluded = trajectory.occluded.accessor<bool, 1>();
  std::vector<torch::Tensor> prior{pos[first_time].clone()};
  for (int64_t t = first_time + 1; t < length; ++t) {
    prior.push_back((occluded[t - 1] ? prior.back() : pos[t - 1]) + v);
  }
  return torch::stack(prior, 0);
}

torch::Tensor perturb_visible_priors(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                     const torch::Tensor& prior, double noise, at::Generator& generator) {
  DND_CHECK(prior.dim() == 2 && prior.size(0) == trajectory.length() - first_time && prior.size(1) == 2,
            "perturb_visible_priors: prior must be (", trajectory.length() - first_time, ", 2), got ",
            prior.sizes());
  if (noise == 0) return prior;
  const auto visible = trajectory.occluded.slice(0, first_time).logical_not().unsqueeze(1).to(prior.device());
  const auto offset = torch::randn(prior.sizes(), generator).to(prior.device(), prior.scalar_type()) * noise;
  return prior + offset * visible.to(prior.dtype());
}

torch::Tensor teacher_forcing_heatmap_rows(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                           int64_t stage, bool heatmap_always) {
  const int64_t samples = trajectory.length() - first_time;
  if (stage == 2 && heatmap_always) return torch::arange(samples, torch::kInt64);
  return trajectory.occluded.slice(0, first_time).nonzero().flatten();
}

DiskTask::DiskTask(const Config& config) : config_(config), device_(config.runtime.device) {
  DND_CHECK(config.task == "disk", "DiskTask needs task: disk");
  seed_torch(config.seed);
  model_ = models::DndDisk(config);
  model_->to(device_);
  reader_ = std::make_unique<datasets::DiskSequenceReader>(config.disk.data.dir, "train");
  DND_CHECK(reader_->size() > 0, "the train split at '", reader_->root(), "' has no sequences");
  reader_->check_generated_by(config.disk.generator);
  const int64_t first = datasets::first_sample_time(config.disk.data);
  if (config.train.stage == 3 && !config.train.bptt_trains_encoder) {  // the transformer and U-Net train
    for (auto& p : model_->vision_encoder->image_encoder_parameters()) p.set_requires_grad(false);
  }
  samples_per_step_ = config.train.stage == 3 ? config.train.bptt_window * config.train.bptt_windows
                                              : reader_->frames() - first;
}

std::shared_ptr<torch::nn::Module> DiskTask::make_model_copy() const {
  auto copy = models::DndDisk(config_);
  copy->to(device_);
  return copy.ptr();
}

void DiskTask::start_at(int64_t step) {
  step_ = step;
  epoch_ = -1;
  stream_.reset();
}

datasets::DiskTrajectory DiskTask::next_trajectory() {
  // Step s uses trajectory (s mod n) of epoch s / n's shuffled order, so a resumed run sees the same data.
  const int64_t n = reader_->size();
  const int64_t epoch = step_ / n, offset = step_ % n;
  if (epoch != epoch_ || !stream_) {
    auto order = datasets::epoch_order(n, config_.seed, epoch, true);
    order.erase(order.begin(), order.begin() + offset);
    stream_ = std::make_unique<datasets::DiskTrajectoryStream>(*reader_, std::move(order),
                                                               config_.disk.data.prefetch_trajectories);
    epoch_ = epoch;
  }
  auto t = stream_->next();
  DND_CHECK(t.has_value(), "trajectory stream ended early");
  ++step_;
  return std::move(*t);
}

torch::Tensor DiskTask::loss(at::Generator& generator) {
  const auto trajectory = next_trajectory();
  return config_.train.stage == 3 ? bptt_loss(trajectory, generator)
                                  : teacher_forcing_loss(trajectory, generator);
}

torch::Tensor DiskTask::teacher_forcing_loss(const datasets::DiskTrajectory& t, at::Generator& generator) {
  const auto& data = config_.disk.data;
  const int64_t first = datasets::first_sample_time(data), length = t.length();
  const int64_t samples = length - first;
  // Each frame is encoded once and its token shared by the (up to C+1) samples whose context holds it.
  const auto frame_tokens = encode_normalized(model_, config_, t.frames.to(device_));  // (T, E)
  const auto index = context_index_table(data, length).to(device_);
  const auto context = frame_tokens.index_select(0, index.flatten()).view({samples, index.size(1), -1});
  // Last slot: the heatmap of the prior where the target is occluded at t (in every sample in stage 2 with
  // disk.stage2_heatmap_always), else frame t itself.
  // With disk.condition_on_prior the prior also enters the condition, in the same samples (zero elsewhere).
  auto last = context.select(1, index.size(1) - 1);
  auto prior = torch::zeros({samples, 2}, frame_tokens.options());
  const auto heatmap_rows =
      teacher_forcing_heatmap_rows(t, first, config_.train.stage, config_.disk.stage2_heatmap_always).to(device_);
  if (heatmap_rows.numel() > 0) {
    auto full_prior = teacher_forcing_prior(t, first, config_.train.stage).to(device_);
    if (config_.train.stage == 2) {
      full_prior = perturb_visible_priors(t, first, full_prior, config_.disk.prior_noise_std, generator);
    }
    const auto rows_prior = full_prior.index_select(0, heatmap_rows);
    const auto heat =
        datasets::binary_heatmap(rows_prior, config_.disk.generator.image_size, data.heatmap_radius);
    last = last.index_put({heatmap_rows}, encode_normalized(model_, config_, heat));
    prior = prior.index_put({heatmap_rows}, rows_prior);
  }
  const auto cond = update_condition(model_, config_, torch::cat({context, last.unsqueeze(1)}, 1), prior);
  const auto target = (t.position.slice(0, first).to(device_) / data.position_scale)
                          .unsqueeze(1)
                          .expand({samples, config_.diffusion.horizon, 2});
  return model_->update->loss(target.contiguous(), cond, generator);
}

torch::Tensor DiskTask::bptt_loss(const datasets::DiskTrajectory& t, at::Generator& generator) {
  // Stage 3: the filter unrolled over windows of W steps, each step K reverse-diffusion steps with
  // reparameterised noise and a soft heatmap, the next step conditioned on the sampled state; gradients flow
  // through the whole chain into the U-Net, ViNT and the heatmap's centre.
  const auto& data = config_.disk.data;
  const int64_t first = datasets::first_sample_time(data), length = t.length();
  const int64_t window = std::min(config_.train.bptt_window, length - first);
  const int64_t windows = config_.train.bptt_windows;
  const auto starts = torch::randint(first, length - window + 1, {windows}, generator, torch::kInt64);
  const auto frame_tokens = encode_normalized(model_, config_, t.frames.to(device_));  // (T, E)
  const auto pos = t.position.to(device_);
  const auto v = t.velocity[first].to(device_).unsqueeze(0).expand({windows, 2});
  auto prior = pos.index_select(0, starts.to(device_));  // each window starts at the ground truth
  torch::Tensor total = torch::zeros({}, pos.options());
  for (int64_t j = 0; j < window; ++j) {
    std::vector<torch::Tensor> context;
    const auto times = starts + j;
    for (int64_t k = data.context_frames; k >= 0; --k) {
      context.push_back(frame_tokens.index_select(0, (times - k * data.frame_spacing).to(device_)));
    }
    const auto estimate = dnd_disk_update(model_, config_, torch::stack(context, 1), prior, true, generator);
    const auto truth = pos.index_select(0, times.to(device_));
    total = total + torch::mse_loss(estimate / data.position_scale, truth / data.position_scale);
    prior = estimate + v;
  }
  return total / static_cast<double>(window);
}

}  // namespace dnd::train
