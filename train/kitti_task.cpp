#include "train/kitti_task.h"

#include <torch/torch.h>

#include <algorithm>
#include <cstdio>

#include "src/core/check.h"
#include "src/core/rng.h"
#include "src/filters/kitti_filter_math.h"
#include "src/filters/kitti_baseline_filter.h"
#include "src/filters/kitti_dnd_filter.h"
#include "src/filters/kitti_smoother.h"
#include "src/filters/process_models.h"
#include "src/filters/kitti_methods.h"

namespace dnd::train {

torch::Tensor teacher_forcing_prior(models::KittiModel& model, const torch::Tensor& previous_truth,
                                    const torch::Tensor& use_truth, double dt) {
  const auto truth = model->normalize_state(filters::Unicycle(dt).predict(previous_truth));
  return torch::where(use_truth.unsqueeze(1), truth, torch::zeros_like(truth));
}

std::vector<double> process_residual_rms(const std::vector<datasets::KittiTrajectory>& trajectories, double dt) {
  const filters::Unicycle unicycle(dt);
  auto sum = torch::zeros({5}, torch::kFloat64);
  int64_t count = 0;
  for (const auto& t : trajectories) {
    if (t.length() < 2) continue;
    const auto state = t.state.to(torch::kFloat64);
    const auto previous = state.narrow(0, 0, t.length() - 1), next = state.narrow(0, 1, t.length() - 1);
    const auto residual = filters::state_difference(next, unicycle.predict(previous)) *
                          filters::kitti_k_units(torch::TensorOptions(torch::kFloat64));
    sum += residual.pow(2).sum(0);
    count += t.length() - 1;
  }
  DND_CHECK(count > 0, "process_residual_rms: no trajectory has two samples");
  const auto rms = (sum / static_cast<double>(count)).sqrt();
  return std::vector<double>(rms.data_ptr<double>(), rms.data_ptr<double>() + 5);
}

KittiTask::KittiTask(const Config& config)
    : config_(config), device_(torch::Device(config.runtime.device)), loss_(filters::kitti_stage_loss(config)) {
  seed_torch(derive_seed(config.seed, "init"));
  model_ = filters::make_kitti_model(config);
  const auto fold = datasets::kitti_fold(config.kitti.data.folds, config.kitti.data.fold,
                                         config.kitti.data.val_sequences);
  const datasets::KittiReader reader(config.kitti.data);
  train_ = reader.load_all(fold.train);
  DND_CHECK(!train_.empty(), "kitti: fold ", fold.index, " has no training trajectories under ",
            config.kitti.data.dir);
  const auto stats = datasets::compute_kitti_stats(train_);
  const auto t = [](const std::vector<double>& v) { return torch::tensor(v, torch::kFloat32); };
  model_->set_statistics(torch::cat({t(stats.image_mean), t(stats.diff_mean)}),
                         torch::cat({t(stats.image_std), t(stats.diff_std)}), t(stats.state_mean),
                         t(stats.state_std));
  model_->to(device_);
  for (const auto& trajectory : train_) {
    DND_CHECK(trajectory.length() >= 2, "kitti: trajectory ", trajectory.name(), " has ", trajectory.length(),
              " samples; training needs at least 2");
  }
  if (config.train.stage == 3) {
    // DnD: the fusion and the U-Net train, the CNN stays unless bptt_trains_encoder; the smoother learns its
    // noise models only (the sensor's velocities stay as stage 0 trained them).
    const auto sensor = filters::kitti_method(config.kitti.method).sensor_in_stage3;
    if (sensor == filters::SensorInStage3::kFrozen ||
        (sensor == filters::SensorInStage3::kAsConfigured && !config.train.bptt_trains_encoder)) {
      for (auto& p : model_->sensor->parameters()) p.set_requires_grad(false);
    }
    windows_ = datasets::training_windows(train_, config.kitti.data.train_window, config.kitti.data.train_stride);
    DND_CHECK(!windows_.empty(), "kitti: no training trajectory holds a window of kitti.data.train_window = ",
              config.kitti.data.train_window, " samples");
  }
}

int64_t KittiTask::batch_size() const {
  return config_.train.stage == 3 ? config_.train.bptt_windows * config_.kitti.data.train_window
                                  : config_.train.batch_size;
}

bool KittiTask::fit_before_training() {
  auto& heads = model_->heads;
  if (config_.train.stage != 3 || !config_.kitti.baseline.noise_init_from_residuals || !heads ||
      !heads->process_bias.defined()) {
    return false;
  }
  const auto q_std = process_residual_rms(train_, config_.kitti.data.dt);
  // The sensor as the run starts (train.init_from), in evaluation mode, on samples of the training sequences.
  at::Generator generator = make_cpu_generator(derive_seed(config_.seed, "noise_init_from_residuals"));
  int64_t total = 0;
  for (const auto& t : train_) total += t.length();
  const auto samples = draw_samples(std::min(total, kNoiseFitSamples), 0, 1, generator);
  const bool was_training = model_->is_training();
  model_->eval();
  const auto k_units = filters::kitti_k_units(torch::TensorOptions(torch::kFloat64));
  auto sum = torch::zeros({2}, torch::kFloat64);
  {
    torch::NoGradGuard no_grad;
    constexpr int64_t kChunk = 256;
    for (int64_t begin = 0; begin < samples.size(0); begin += kChunk) {
      const auto chunk = samples.narrow(0, begin, std::min(kChunk, samples.size(0) - begin));
      const auto z = model_->denormalize_velocities(model_->sensor->velocities(model_->encode(gather_observations(chunk, 0))));
      const auto truth = gather_states(chunk, 0).slice(1, 3, 5);
      sum += ((z - truth).to(torch::kFloat64).cpu() * k_units.narrow(0, 3, 2)).pow(2).sum(0);
    }
  }
  model_->train(was_training);
  const auto r = (sum / static_cast<double>(samples.size(0))).sqrt();
  const std::vector<double> r_std(r.data_ptr<double>(), r.data_ptr<double>() + 2);
  heads->start_noise_at(q_std, r_std);
  std::fprintf(stderr,
               "noise models start from the training residuals (K units): Q std %.4g %.4g %.4g %.4g %.4g, "
               "R std %.4g %.4g (sensor on %lld samples)\n",
               q_std[0], q_std[1], q_std[2], q_std[3], q_std[4], r_std[0], r_std[1],
               static_cast<long long>(samples.size(0)));
  return true;
}

std::shared_ptr<torch::nn::Module> KittiTask::make_model_copy() const {
  auto copy = filters::make_kitti_model(config_);
  copy->to(device_);
  return copy.ptr();
}

torch::Tensor KittiTask::draw_samples(int64_t count, int64_t first, int64_t span,
                                      at::Generator& generator) const {
  std::vector<int64_t> cumulative{0};
  for (const auto& t : train_) cumulative.push_back(cumulative.back() + std::max<int64_t>(0, t.length() - span - first + 1));
  const auto draws = torch::randint(cumulative.back(), {count}, generator, torch::kInt64);
  auto out = torch::empty({count, 2}, torch::kInt64);
  auto d = draws.accessor<int64_t, 1>();
  auto o = out.accessor<int64_t, 2>();
  for (int64_t i = 0; i < count; ++i) {
    const auto it = std::upper_bound(cumulative.begin(), cumulative.end(), d[i]) - 1;
    o[i][0] = it - cumulative.begin();
    o[i][1] = first + (d[i] - *it);
  }
  return out;
}

torch::Tensor KittiTask::gather_observations(const torch::Tensor& samples, int64_t offset) const {
  std::vector<torch::Tensor> rows;
  auto s = samples.accessor<int64_t, 2>();
  for (int64_t i = 0; i < samples.size(0); ++i) {
    const int64_t j = s[i][1] + offset;
    rows.push_back(train_[static_cast<size_t>(s[i][0])].observations(j, j + 1));
  }
  return torch::cat(rows, 0).to(device_);
}

MetricRow KittiTask::monitored_values() {
  if (!model_->heads) return {};
  return model_->heads->monitored_values();
}

torch::Tensor KittiTask::gather_states(const torch::Tensor& samples, int64_t offset) const {
  std::vector<torch::Tensor> rows;
  auto s = samples.accessor<int64_t, 2>();
  for (int64_t i = 0; i < samples.size(0); ++i) {
    rows.push_back(train_[static_cast<size_t>(s[i][0])].state[s[i][1] + offset]);
  }
  return torch::stack(rows, 0).to(device_);
}

torch::Tensor KittiTask::loss(at::Generator& generator, const BatchShard& shard) {
  const int64_t step = step_++;
  if (loss_ == filters::KittiLoss::kMixtureRollout && step < config_.kitti.baseline.likelihood_pretrain_steps)
    return likelihood_pretrain_loss(generator, shard);
  switch (loss_) {
    case filters::KittiLoss::kSensor:
      return sensor_loss(generator, shard);
    case filters::KittiLoss::kDiffusion:
      return teacher_forcing_loss(generator, shard);
    case filters::KittiLoss::kDndBptt:
      return bptt_loss(generator, shard);
    case filters::KittiLoss::kFilterRollout:
    case filters::KittiLoss::kMixtureRollout:
    case filters::KittiLoss::kPoseRollout:
    case filters::KittiLoss::kSmootherSolve:
      return filter_loss(generator, shard);
    case filters::KittiLoss::kNone:
      break;
  }
  throw Error("KittiTask: no loss for this stage");
}

torch::Tensor KittiTask::sensor_loss(at::Generator& generator, const BatchShard& shard) {
  const auto samples = shard.mine(draw_samples(shard.global(config_.train.batch_size), 0, 1, generator));
  const auto feature = model_->encode(gather_observations(samples, 0));
  const auto truth = model_->normalize_velocities(gather_states(samples, 0).slice(1, 3, 5));
  return torch::mse_loss(model_->sensor->velocities(feature), truth);
}

torch::Tensor KittiTask::likelihood_pretrain_loss(at::Generator& generator, const BatchShard& shard) {
  const int64_t batch = config_.train.batch_size;
  const auto samples = shard.mine(draw_samples(shard.global(batch), 0, 1, generator));
  torch::Tensor feature;
  {
    torch::NoGradGuard no_grad;  // the likelihood alone trains
    feature = model_->encode(gather_observations(samples, 0));
  }
  const auto& b = config_.kitti.baseline;
  const auto truth = model_->normalize_velocities(gather_states(samples, 0).slice(1, 3, 5));  // (B, 2)
  const auto draw = [&](const torch::Tensor& t) { return shard.mine(t).to(device_); };
  const auto good = truth + draw(torch::randn({shard.global(batch), 2}, generator)) * b.likelihood_pretrain_good_std;
  const auto sign = draw(torch::randint(2, {shard.global(batch), 2}, generator).to(torch::kFloat32)) * 2 - 1;
  const auto offset = draw(torch::randn({shard.global(batch), 2}, generator)) * b.likelihood_pretrain_bad_std +
                      b.likelihood_pretrain_bad_mean;
  const auto bad = truth + sign * offset;
  const auto l = model_->heads->log_likelihood(feature, torch::stack({good, bad}, 1));  // (B, 2)
  return (-torch::log(l.select(1, 0).clamp_min(1e-6)) - torch::log((1 - l.select(1, 1)).clamp_min(1e-6))).mean();
}

torch::Tensor KittiTask::teacher_forcing_loss(at::Generator& generator, const BatchShard& shard) {
  const int64_t batch = config_.train.batch_size;
  const auto samples = shard.mine(draw_samples(shard.global(batch), 1, 1, generator));
  const auto feature = model_->encode(gather_observations(samples, 0));
  // Stage 1: the predicted state is zero; stage 2: the ground truth's prediction with probability p.
  const double p = config_.train.stage == 2 ? config_.kitti.prior_ground_truth_probability : 0.0;
  const auto use_truth = (shard.mine(torch::rand({shard.global(batch)}, generator)) < p).to(device_);
  auto prior = teacher_forcing_prior(model_, gather_states(samples, -1), use_truth, config_.kitti.data.dt);
  if (config_.train.stage == 2 && config_.kitti.prior_noise_std > 0) {
    // Teaches the update that an estimated prior is not exact: noise on the ground-truth rows only.
    const auto noise =
        shard.mine(torch::randn({shard.global(batch), prior.size(1)}, generator)).to(device_) *
        config_.kitti.prior_noise_std;
    prior = prior + noise * use_truth.unsqueeze(1).to(prior.dtype());
  }
  const auto target = model_->normalize_velocities(gather_states(samples, 0).slice(1, 3, 5));
  const auto x0 = target.unsqueeze(1).expand({batch, config_.diffusion.horizon, 2}).contiguous();
  return model_->update->loss(x0, model_->condition(feature, prior, use_truth), generator, shard);
}

std::pair<torch::Tensor, torch::Tensor> KittiTask::draw_windows(at::Generator& generator,
                                                                const BatchShard& shard) const {
  const auto picks = shard.mine(torch::randint(static_cast<int64_t>(windows_.size()),
                                               {shard.global(config_.train.bptt_windows)}, generator, torch::kInt64));
  auto starts = torch::empty({picks.size(0), 2}, torch::kInt64);
  for (int64_t i = 0; i < picks.size(0); ++i) {
    const auto& w = windows_[static_cast<size_t>(picks[i].item<int64_t>())];
    starts[i][0] = w.trajectory;
    starts[i][1] = w.start;
  }
  std::vector<torch::Tensor> truth;
  for (int64_t j = 0; j < config_.kitti.data.train_window; ++j) truth.push_back(gather_states(starts, j));
  return {starts, torch::stack(truth)};
}

torch::Tensor KittiTask::filter_loss(at::Generator& generator, const BatchShard& shard) {
  // The baseline unrolled over whole training windows from (a perturbed) truth of their first sample.
  const int64_t window = config_.kitti.data.train_window;
  const auto [starts, truth] = draw_windows(generator, shard);  // truth (W, B, 5)
  const int64_t batch = starts.size(0);
  std::vector<torch::Tensor> observations;
  for (int64_t j = 1; j < window; ++j) observations.push_back(gather_observations(starts, j));
  const auto features = model_->encode(torch::cat(observations, 0)).view({window - 1, batch, -1});
  const auto& b = config_.kitti.baseline;
  auto initial = truth[0];
  if (b.train_initial_noise) {  // Kloss et al.: v and omega of the initial state perturbed, the pose exact
    const auto units = filters::kitti_k_units(initial.options());
    auto noise = shard.mine(torch::randn({shard.global(batch), 5}, generator)).to(device_) *
                 (torch::tensor(b.initial_std, initial.options()) / units);
    noise.narrow(1, 0, 3).zero_();
    initial = initial + noise;
  }
  // The filter's own noise (particles, sigma points' resampling): a seed of this rank's.
  const uint64_t seed =
      static_cast<uint64_t>(torch::randint(int64_t{1} << 62, {1}, shard.own_or(generator)).item<int64_t>());
  auto filter = filters::make_kitti_filter(model_, config_, seed);
  auto& learned = dynamic_cast<filters::KittiBaselineFilter&>(*filter);
  const auto target = truth.narrow(0, 1, window - 1);
  if (loss_ == filters::KittiLoss::kSmootherSolve) {
    auto& smoother = dynamic_cast<filters::KittiSmoother&>(learned);
    const auto solved = smoother.solve(features, initial, target, b.smoother_iterations_train);
    const auto d = filters::state_difference(target, solved) * filters::kitti_k_units(solved.options());
    return (b.smoother_loss == SmootherLoss::kVel ? d.narrow(2, 3, 2) : d.narrow(2, 0, 2)).pow(2).sum(-1).mean();
  }
  const auto out = learned.rollout(features, initial, true);
  const auto error = filters::squared_error_k_units(out.means, target);
  if (loss_ == filters::KittiLoss::kPoseRollout) {  // Yi et al.: the pose alone
    const auto d = filters::state_difference(target, out.means) * filters::kitti_k_units(target.options());
    return d.narrow(2, 0, 3).pow(2).sum(-1).mean();
  }
  if (b.loss == FilterLoss::kError) return error.mean().to(torch::kFloat32);
  const auto nll = loss_ == filters::KittiLoss::kMixtureRollout
                       ? filters::mixture_nll_k_units(out.particles, out.log_weights, target, b.mixture_std)
                       : filters::gaussian_nll_k_units(out.means, out.covariances, target);
  if (b.loss == FilterLoss::kLike) return nll.mean().to(torch::kFloat32);
  return (0.5 * (error.mean() + nll.mean())).to(torch::kFloat32);
}

torch::Tensor KittiTask::bptt_loss(at::Generator& generator, const BatchShard& shard) {
  // DnD's filter unrolled over whole training windows from the ground truth of their first sample through its
  // own recursion (KittiDndFilter::rollout): every step's K-step reverse chain is differentiable, and the next
  // prediction starts from the sampled state. The MSE of the normalised velocities.
  const int64_t window = config_.kitti.data.train_window;
  const auto [starts, truth_states] = draw_windows(generator, shard);
  std::vector<torch::Tensor> observations;
  for (int64_t j = 1; j < window; ++j) observations.push_back(gather_observations(starts, j));
  const auto filter = filters::make_kitti_filter(model_, config_, 0);
  auto* dnd = dynamic_cast<filters::KittiDndFilter*>(filter.get());
  DND_CHECK(dnd, "kitti.method ", config_.kitti.method, ": its filter has no DnD rollout");
  const auto out = dnd->rollout(torch::stack(observations, 0), truth_states[0], shard.own_or(generator));
  torch::Tensor total = torch::zeros({}, truth_states.options());
  for (int64_t j = 1; j < window; ++j) {
    const auto truth = model_->normalize_velocities(truth_states[j].slice(1, 3, 5));
    total = total + torch::mse_loss(out.normalized_velocities[j - 1], truth);
  }
  return total / static_cast<double>(window - 1);
}

}  // namespace dnd::train
