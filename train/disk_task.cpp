#include "train/disk_task.h"

#include <torch/torch.h>

#include <algorithm>

#include "src/core/check.h"
#include "src/core/rng.h"
#include "src/filters/disk_dnd_filter.h"
#include "src/filters/disk_methods.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/process_models.h"

namespace dnd::train {

torch::Tensor teacher_forcing_positions(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                        int64_t stage) {
  const auto truth = trajectory.position.slice(0, first_time);
  if (stage == 1) return truth.clone();
  DND_CHECK(stage == 2, "teacher forcing has stages 1 and 2, got ", stage);
  return filters::ConstantVelocity::through_occlusions(truth, trajectory.velocity[first_time],
                                                       trajectory.occluded.slice(0, first_time));
}

torch::Tensor perturb_visible_priors(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                     const torch::Tensor& prior, double noise, at::Generator& generator,
                                     const BatchShard& shard) {
  DND_CHECK(prior.dim() == 2 && prior.size(0) == trajectory.length() - first_time && prior.size(1) == 2,
            "perturb_visible_priors: prior must be (", trajectory.length() - first_time, ", 2), got ",
            prior.sizes());
  if (noise == 0) return prior;
  const auto visible = trajectory.occluded.slice(0, first_time).logical_not().unsqueeze(1).to(prior.device());
  const auto draw = torch::randn({shard.global(prior.size(0)), 2}, generator);
  const auto offset = shard.mine(draw).to(prior.device(), prior.scalar_type()) * noise;
  return prior + offset * visible.to(prior.dtype());
}

torch::Tensor teacher_forcing_heatmap_rows(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                           int64_t stage, bool heatmap_always) {
  const int64_t samples = trajectory.length() - first_time;
  if (stage == 2 && heatmap_always) return torch::arange(samples, torch::kInt64);
  return trajectory.occluded.slice(0, first_time).nonzero().flatten();
}

DiskTask::DiskTask(const Config& config) : config_(config), device_(config.runtime.device) {
  loss_ = filters::disk_stage_loss(config);  // the method trains in this stage
  seed_torch(config.seed);
  model_ = filters::make_disk_model(config);
  model_->to(device_);
  reader_ = std::make_unique<datasets::DiskSequenceReader>(config.disk.data.dir, "train");
  DND_CHECK(reader_->size() > 0, "the train split at '", reader_->root(), "' has no sequences");
  reader_->check_generated_by(config.disk.generator);
  const int64_t first = datasets::first_sample_time(config.disk.data);
  if (config.train.stage == 3 && !config.train.bptt_trains_encoder) {  // the rest trains, the encoder stays
    for (auto& p : model_->vision_encoder->image_encoder_parameters()) p.set_requires_grad(false);
  }
  samples_per_step_ = config.train.stage == 3 ? config.train.bptt_window * config.train.bptt_windows
                                              : reader_->frames() - first;
}

std::shared_ptr<torch::nn::Module> DiskTask::make_model_copy() const {
  auto copy = filters::make_disk_model(config_);
  copy->to(device_);
  return copy.ptr();
}

MetricRow DiskTask::monitored_values() {
  MetricRow values;
  if (!model_->process_noise_log_std.defined()) return values;
  torch::NoGradGuard no_grad;
  const auto stds = model_->process_noise_log_std.exp().to(torch::kCPU);
  const char* names[] = {"q_std_x", "q_std_y", "q_std_vx", "q_std_vy"};
  for (int64_t i = 0; i < 4; ++i) values.emplace_back(names[i], stds[i].item<double>());
  if (!model_->noise_head.is_empty()) {
    values.emplace_back("r_weight_max", model_->noise_head->weight.abs().max().item<double>());
  }
  return values;
}

TensorMap DiskTask::fit_after_training(torch::nn::Module& model) {
  const auto fit = filters::disk_method(config_.disk.method).fit_after_training;
  if (!fit) return {};
  auto typed = std::dynamic_pointer_cast<models::DiskModelImpl>(model.shared_from_this());
  DND_CHECK(typed, "DiskTask::fit_after_training: the model is not a DiskModel");
  models::DiskModel disk_model(typed);
  return fit(disk_model, config_);
}

void DiskTask::start_at(int64_t step) {
  step_ = step;
  epoch_ = -1;
  stream_.reset();
}

datasets::DiskTrajectory DiskTask::next_trajectory(const BatchShard& shard) {
  // Step s of rank r of N uses trajectory g = s·N + r (g = s in one process) of the concatenated shuffled
  // epoch orders: position g mod n of epoch g / n, so a resumed run sees the same data.
  const int64_t n = reader_->size();
  const int64_t g = step_ * shard.count + shard.index;
  const int64_t epoch = g / n;
  if (epoch != epoch_ || !stream_ || shard.count != stream_ranks_) {
    const auto order = datasets::epoch_order(n, config_.seed, epoch, true);
    std::vector<int64_t> ahead;  // this rank's trajectories of the epoch from g on
    for (int64_t p = g % n; p < n; ++p)
      if ((epoch * n + p) % shard.count == shard.index) ahead.push_back(order[static_cast<size_t>(p)]);
    stream_ = std::make_unique<datasets::DiskTrajectoryStream>(*reader_, std::move(ahead),
                                                               config_.disk.data.prefetch_trajectories);
    epoch_ = epoch;
    stream_ranks_ = shard.count;
  }
  auto t = stream_->next();
  DND_CHECK(t.has_value(), "trajectory stream ended early");
  ++step_;
  return std::move(*t);
}

torch::Tensor DiskTask::loss(at::Generator& generator, const BatchShard& shard) {
  const auto trajectory = next_trajectory(shard);
  switch (loss_) {
    case filters::DiskLoss::kDiffusion:
    case filters::DiskLoss::kHeadRmse:
      return teacher_forcing_loss(trajectory, generator, shard);
    case filters::DiskLoss::kRollout:
      return bptt_loss(trajectory, generator, shard);
    case filters::DiskLoss::kNone:
      break;
  }
  throw Error("DiskTask: no loss for this stage");
}

torch::Tensor DiskTask::teacher_forcing_loss(const datasets::DiskTrajectory& t, at::Generator& generator,
                                             const BatchShard& shard) {
  const auto& data = config_.disk.data;
  const int64_t first = datasets::first_sample_time(data), length = t.length();
  const int64_t samples = length - first;
  // Each frame is encoded once and its token shared by the (up to C+1) samples whose context holds it.
  const auto frame_tokens = filters::encode_images(model_, config_, t.frames.to(device_));  // (T, E)
  const auto index = filters::context_index_table(data, length).to(device_);
  auto tokens = frame_tokens.index_select(0, index.flatten()).view({samples, index.size(1), -1});
  auto prior = torch::zeros({samples, 2}, frame_tokens.options());
  if (config_.disk.use_prediction) {
    // Last slot: the heatmap of the prior where the target is occluded at t (in every sample in stage 2 with
    // disk.stage2_heatmap_always), else frame t itself. With disk.condition_on_prior the prior also enters
    // the condition, in the same samples (zero elsewhere).
    auto last = tokens.select(1, index.size(1) - 1);
    const auto rows =
        teacher_forcing_heatmap_rows(t, first, config_.train.stage, config_.disk.stage2_heatmap_always).to(device_);
    if (rows.numel() > 0) {
      auto full_prior = teacher_forcing_positions(t, first, config_.train.stage).to(device_);
      if (config_.train.stage == 2)
        full_prior = perturb_visible_priors(t, first, full_prior, config_.disk.prior_noise_std, generator, shard);
      const auto rows_prior = full_prior.index_select(0, rows);
      const auto heat = filters::prior_heatmap(config_, rows_prior, filters::HeatmapKind::kBinary);
      last = last.index_put({rows}, filters::encode_images(model_, config_, heat));
      prior = prior.index_put({rows}, rows_prior);
    }
    tokens = torch::cat({tokens, last.unsqueeze(1)}, 1);
  }
  const auto cond = filters::disk_condition(model_, config_, tokens, prior);
  const auto target = t.position.slice(0, first).to(device_) / data.position_scale;  // (S, 2)
  if (loss_ == filters::DiskLoss::kDiffusion) {
    return model_->update->loss(
        target.unsqueeze(1).expand({samples, config_.diffusion.horizon, 2}).contiguous(), cond, generator, shard);
  }
  // The linear head: the RMSE of the normalised position, as the reference trains VinT.
  return torch::mse_loss(model_->output_layer->forward(cond).slice(1, 0, 2), target).sqrt();
}

torch::Tensor DiskTask::window_starts(const datasets::DiskTrajectory& t, at::Generator& generator,
                                      const BatchShard& shard) const {
  const int64_t first = datasets::first_sample_time(config_.disk.data);
  const int64_t window = std::min(config_.train.bptt_window, t.length() - first);
  return shard.mine(torch::randint(first, t.length() - window + 1, {shard.global(config_.train.bptt_windows)},
                                   generator, torch::kInt64));
}

torch::Tensor DiskTask::bptt_loss(const datasets::DiskTrajectory& t, at::Generator& generator,
                                   const BatchShard& shard) {
  // Stage 3: the method's filter unrolled over windows of W steps from the truth at their first frame, through
  // its own recursion with gradients (DiskRollout), the MSE of its estimates.
  const auto& data = config_.disk.data;
  const int64_t first = datasets::first_sample_time(data);
  const auto starts = window_starts(t, generator, shard).to(device_);
  const auto pos = t.position.to(device_);
  const auto v = t.velocity[first].to(device_).unsqueeze(0).expand({starts.size(0), 2});
  filters::DiskWindows windows{t.frames.to(device_), starts, std::min(config_.train.bptt_window, t.length() - first),
                               torch::cat({pos.index_select(0, starts), v}, 1)};
  const auto filter = filters::make_disk_filter(model_, config_, {}, 0);
  auto* recursion = dynamic_cast<filters::DiskRollout*>(filter.get());
  DND_CHECK(recursion, "disk.method ", config_.disk.method, ": its filter has no rollout to train through");
  const auto estimates = recursion->rollout(windows, shard.own_or(generator));  // (W steps, windows, 2) pixels
  torch::Tensor total = torch::zeros({}, pos.options());
  for (int64_t j = 0; j < windows.length; ++j) {
    total = total + torch::mse_loss(estimates[j] / data.position_scale,
                                    pos.index_select(0, starts + j) / data.position_scale);
  }
  return total / static_cast<double>(windows.length);
}

}  // namespace dnd::train
