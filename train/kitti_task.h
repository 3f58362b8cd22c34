// Task "kitti": the training stages of the DnD filter of the paper's KITTI visual-odometry experiment
// (docs/design.md §9). The filters themselves are in src/filters/ (kitti_dnd_filter.h).
#pragma once

#include <ATen/core/Generator.h>

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "datasets/kitti_dataset.h"
#include "models/kitti_model.h"
#include "src/filters/kitti_methods.h"
#include "train/trainer.h"

namespace dnd::train {

// Stage-2 teacher-forcing prior, normalised (B, 5): the process model applied to the ground truth of the
// previous sample where `use_truth` (B,) bool is set, else zeros (the normalised "no information" state).
torch::Tensor teacher_forcing_prior(models::KittiModel& model, const torch::Tensor& previous_truth,
                                    const torch::Tensor& use_truth, double dt);

// The RMS over `trajectories` of the unicycle's one-step residuals on the truth, state_t - f(state_{t-1}) with
// the angles wrapped, per dimension in K units (m, m, deg, m/s, deg/s): 5 values, the process noise the truth
// shows (kitti.baseline.noise_init_from_residuals).
std::vector<double> process_residual_rms(const std::vector<datasets::KittiTrajectory>& trajectories, double dt);

// Training on the training sequences of fold kitti.data.fold, as config.train.stage says:
//   0: sensor pretraining, MSE of the velocity head on the normalised (v, omega) of random samples;
//   1: teacher forcing with a zero prior (docs/design.md §9);
//   2: teacher forcing with the ground-truth prior with probability kitti.prior_ground_truth_probability
//      (plus N(0, kitti.prior_noise_std^2) in normalised units when that is > 0), else the zero prior;
//   3: backpropagation through time over train.bptt_windows training windows per step (kitti.data.train_window
//      samples, starts every train_stride): DnD each step K reverse-diffusion steps with reparameterised
//      noise, the next step predicted from the sampled state; a baseline (kitti.method) end to end through
//      its filter (src/filters/kitti_baseline_filter.h) with the loss kitti.baseline.loss (the smoother its
//      surrogate loss, LSTM (uni.) the squared pose error).
// A baseline trains with stages 0 and 3 only.
// The normalisation statistics are computed on the training trajectories at construction.
class KittiTask : public TrainingTask {
 public:
  explicit KittiTask(const Config& config);

  torch::nn::Module& model() override { return *model_; }
  int64_t batch_size() const override;
  void start_at(int64_t step) override { step_ = step; }
  torch::Tensor loss(at::Generator& generator, const BatchShard& shard) override;
  bool trains_data_parallel() const override { return true; }
  std::shared_ptr<torch::nn::Module> make_model_copy() const override;
  // A baseline's stage 3 with kitti.baseline.noise_init_from_residuals: Q from process_residual_rms, R from
  // the RMS of the sensor's (v, omega) errors on up to kNoiseFitSamples training samples (drawn from the
  // config's seed), both printed.
  bool fit_before_training() override;
  static constexpr int64_t kNoiseFitSamples = 4096;
  // A baseline's noise models (KittiBaselineHeadsImpl::monitored_values); nothing for DnD and the LSTMs.
  MetricRow monitored_values() override;

  const std::vector<datasets::KittiTrajectory>& trajectories() const { return train_; }

 private:
  // Draws `count` (trajectory, index) pairs uniformly among index in [first, L - span]: (count, 2) int64.
  torch::Tensor draw_samples(int64_t count, int64_t first, int64_t span, at::Generator& generator) const;
  torch::Tensor gather_observations(const torch::Tensor& samples, int64_t offset) const;  // (B, 6, H, W)
  torch::Tensor gather_states(const torch::Tensor& samples, int64_t offset) const;        // (B, 5)
  torch::Tensor sensor_loss(at::Generator& generator, const BatchShard& shard);
  torch::Tensor teacher_forcing_loss(at::Generator& generator, const BatchShard& shard);
  torch::Tensor bptt_loss(at::Generator& generator, const BatchShard& shard);
  torch::Tensor filter_loss(at::Generator& generator, const BatchShard& shard);
  // The dPF's first kitti.baseline.likelihood_pretrain_steps steps: its likelihood alone on single samples.
  torch::Tensor likelihood_pretrain_loss(at::Generator& generator, const BatchShard& shard);
  // train.bptt_windows random training windows: their (trajectory, start) (B, 2) and truth (W, B, 5).
  std::pair<torch::Tensor, torch::Tensor> draw_windows(at::Generator& generator, const BatchShard& shard) const;

  Config config_;
  torch::Device device_;
  filters::KittiLoss loss_;  // of the method in this stage
  int64_t step_ = 0;          // the optimiser step the next loss() is for
  models::KittiModel model_{nullptr};
  std::vector<datasets::KittiTrajectory> train_;
  std::vector<datasets::KittiWindow> windows_;  // stage 3
};

}  // namespace dnd::train
