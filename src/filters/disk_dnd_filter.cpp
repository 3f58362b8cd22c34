#include "src/filters/disk_dnd_filter.h"

#include <ATen/Parallel.h>
#include <torch/torch.h>

#include <optional>
#include <vector>

#include "datasets/disk_dataset.h"
#include "src/core/check.h"
#include "src/core/jobs_ahead.h"
#include "src/core/rng.h"
#include "src/filters/process_models.h"

namespace dnd::filters {

torch::Tensor disk_condition(models::DiskModel& model, const Config& config, const torch::Tensor& tokens,
                             const torch::Tensor& prior) {
  const auto features = model->vision_encoder->aggregate(tokens);
  if (!config.disk.condition_on_prior) return features;
  return torch::cat({features, prior.to(features.dtype()) / config.disk.data.position_scale}, 1);
}

torch::Tensor disk_update(models::DiskModel& model, const Config& config, const torch::Tensor& condition,
                          at::Generator& generator, const models::UnetInference* unet) {
  const double scale = config.disk.data.position_scale;
  if (!model->update) return model->output_layer->forward(condition).slice(1, 0, 2) * scale;
  auto& update = model->update;
  const auto sample = !unet                   ? update->sample(condition, generator)
                      : unet->differentiable() ? update->sample(*unet, condition, generator)
                                               : update->estimate(*unet, condition, generator);
  return sample.select(1, 0) * scale;
}

torch::Tensor dnd_disk_update(models::DiskModel& model, const Config& config, const torch::Tensor& frame_tokens,
                              const torch::Tensor& prior, HeatmapKind heatmap, at::Generator& generator,
                              const models::UnetInference* unet) {
  auto tokens = frame_tokens;
  if (config.disk.use_prediction) {
    const auto heat = encode_images(model, config, prior_heatmap(config, prior, heatmap));
    tokens = torch::cat({frame_tokens, heat.unsqueeze(1)}, 1);
  }
  return disk_update(model, config, disk_condition(model, config, tokens, prior), generator, unet);
}

DiskDndFilter::DiskDndFilter(models::DiskModel model, Config config, at::Generator generator, bool encode_beside)
    : model_(std::move(model)),
      config_(std::move(config)),
      generator_(std::move(generator)),
      belief_generator_(generator_.clone()),
      device_(model_->parameters().front().device()),
      encoder_(model_, config_, encode_beside),
      window_(config_.disk.data) {
  DND_CHECK(model_->update || model_->output_layer, "DiskDndFilter needs a model with a diffusion update or a "
            "linear head (disk.method dnd or vint), not one of disk.method ", config_.disk.method);
  belief_generator_.set_current_seed(derive_seed(generator_.current_seed(), "belief"));
}

bool DiskDndFilter::has_belief() const { return model_->update && config_.diffusion.belief_samples > 0; }

int64_t DiskDndFilter::first_time() const { return datasets::first_sample_time(config_.disk.data); }

void DiskDndFilter::reset(const torch::Tensor& initial_state) {
  check_disk_initial_state("DiskDndFilter", initial_state);
  model_->eval();  // once per sequence, not per step
  if (model_->update) {
    unet_ = std::make_unique<models::UnetInference>(model_->update->inference());
    if (config_.diffusion.unet_float16_columns) unet_->use_float16_columns();
    if (team_) unet_->use_team(team_);
  }
  prior_ = initial_state.slice(1, 0, 2).to(device_, torch::kFloat32);
  velocity_ = initial_state.slice(1, 2, 4).to(device_, torch::kFloat32);
  window_.clear();
  time_ = 0;
}

Belief DiskDndFilter::step(const torch::Tensor& frame) {
  DND_CHECK(prior_.defined(), "DiskDndFilter::step before reset");
  check_disk_frame("DiskDndFilter", frame, prior_.size(0));
  torch::NoGradGuard no_grad;
  const CoreTeam::Use share_with(team_.get());  // the image encoder's 1x1 convolutions
  // Encode: the frame, and the prior's heatmap where this step's update uses it.
  const bool heatmap = time_ >= first_time() && config_.disk.use_prediction;
  const auto tokens = encoder_.encode(frame, heatmap ? prior_ : torch::Tensor());
  return advance(tokens.frame, tokens.heatmap);
}

Belief DiskDndFilter::advance(const torch::Tensor& frame_tokens, torch::Tensor heat_tokens) {
  const int64_t t = time_++;
  window_.push(frame_tokens);
  if (t < first_time()) return {prior_.clone()};
  // Fuse: the context frames' tokens, and the prior's heatmap as ViNT's last token.
  auto tokens = window_.context();
  if (config_.disk.use_prediction) {
    if (!heat_tokens.defined()) heat_tokens = encoder_.heatmap(prior_);
    tokens = torch::cat({tokens, heat_tokens.unsqueeze(1)}, 1);
  }
  // Update: K reverse-diffusion steps conditioned on ViNT's output (or the linear head).
  const auto condition = disk_condition(model_, config_, tokens, prior_);
  const auto estimate = disk_update(model_, config_, condition, generator_, unet_.get());
  Belief belief{estimate};
  if (has_belief()) {  // N more samples of the same update, for the belief alone
    const int64_t n = config_.diffusion.belief_samples;
    const auto samples = model_->update->sample(*unet_, condition.repeat_interleave(n, 0), belief_generator_);
    belief.particles = (samples.select(1, 0) * config_.disk.data.position_scale).view({-1, n, 2});
  }
  // Predict the next step's prior.
  prior_ = ConstantVelocity::predict_position(estimate, velocity_);
  return belief;
}

torch::Tensor DiskDndFilter::rollout(const DiskWindows& windows, at::Generator& generator) {
  const auto& data = config_.disk.data;
  const auto frame_tokens = encode_images(model_, config_, windows.frames);  // (T, E)
  const auto heatmap = stage3_heatmap_kind(config_);
  // The U-Net runs length x K times at batch W: as a differentiable snapshot its layers are small dense
  // products instead of convolutions (the same map; gradients reach the weights through it).
  std::optional<models::UnetInference> unet;
  if (model_->update) unet.emplace(model_->update->inference(/*differentiable=*/true));
  auto prior = windows.initial.slice(1, 0, 2);
  const auto velocity = windows.initial.slice(1, 2, 4);
  std::vector<torch::Tensor> estimates;
  for (int64_t j = 0; j < windows.length; ++j) {
    std::vector<torch::Tensor> context;
    for (int64_t k = data.context_frames; k >= 0; --k) {
      context.push_back(frame_tokens.index_select(0, windows.starts + (j - k * data.frame_spacing)));
    }
    estimates.push_back(dnd_disk_update(model_, config_, torch::stack(context, 1), prior, heatmap, generator,
                                        unet ? &*unet : nullptr));
    prior = ConstantVelocity::predict_position(estimates.back(), velocity);
  }
  return torch::stack(estimates, 0);
}

torch::Tensor DiskDndFilter::run_pipelined(const torch::Tensor& frames, const torch::Tensor& initial_state,
                                           int64_t frames_per_call) {
  DND_CHECK(frames.dim() == 5 && frames.size(2) == 3, "DiskDndFilter::run_pipelined: frames must be (T, B, 3, S, S), "
            "got ", frames.sizes());
  DND_CHECK(frames_per_call >= 1, "DiskDndFilter::run_pipelined: frames_per_call must be >= 1, got ",
            frames_per_call);
  reset(initial_state);
  const int64_t length = frames.size(0), batch = frames.size(1);
  for (int64_t t = 0; t < length; ++t) check_disk_frame("DiskDndFilter", frames[t], batch);
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> tokens(static_cast<size_t>(length)), estimates;
  // Frames first .. first + count - 1 in one encoder call.
  const auto encode = [&](int64_t first, int64_t count) {
    const auto encoded = encoder_.frames(frames.narrow(0, first, count).flatten(0, 1)).view({count, batch, -1});
    for (int64_t i = 0; i < count; ++i) tokens[static_cast<size_t>(first + i)] = encoded[i];
  };
  if (at::get_num_threads() == 1) {
    // The frames are encoded ahead by the side thread, and by this one (a frame at a time, to return to the
    // chain soon) whenever the next step's frame is still being encoded there: the chain of updates waits
    // only for its own frame.
    JobsAhead encodes(length, encode);
    encoder_.pipeline().run_beside(
        [&] {
          try {
            for (int64_t t = 0; t < length; ++t) {
              encodes.wait_for(t);
              estimates.push_back(advance(tokens[static_cast<size_t>(t)], {}).mean);
            }
          } catch (...) {
            encodes.cancel();
            throw;
          }
        },
        [&] { encodes.take_all(frames_per_call); });
  } else {
    for (int64_t t = 0; t < length; ++t) {
      encode(t, 1);
      estimates.push_back(advance(tokens[static_cast<size_t>(t)], {}).mean);
    }
  }
  return torch::stack(estimates, 0);
}

torch::Tensor DiskDndFilter::run_with_priors(const torch::Tensor& frames, const torch::Tensor& initial_state,
                                             const torch::Tensor& priors) {
  DND_CHECK(frames.dim() == 5 && frames.size(2) == 3, "DiskDndFilter::run: frames must be (T, B, 3, S, S), got ",
            frames.sizes());
  DND_CHECK(priors.sizes() == torch::IntArrayRef({frames.size(0), frames.size(1), 2}),
            "DiskDndFilter::run_with_priors: priors must be (T, B, 2) = (", frames.size(0), ", ", frames.size(1),
            ", 2) like the frames, got ", priors.sizes());
  reset(initial_state);
  std::vector<torch::Tensor> estimates;
  for (int64_t t = 0; t < frames.size(0); ++t) {
    if (t >= first_time()) prior_ = priors[t].to(device_, torch::kFloat32);
    estimates.push_back(step(frames[t]).mean);
  }
  return torch::stack(estimates, 0);
}

}  // namespace dnd::filters
