// Task "disk": the training of every method of the paper's disk table (disk.method), one trajectory per
// optimiser step, as small stage functions of the one trainer (train/trainer.h). Which loss a stage has is the
// method's entry in src/filters/disk_methods.h:
//   kDiffusion  (stages 1-2, teacher forcing in parallel over the trajectory's samples, docs/design.md §5)
//               the diffusion loss E|eps - eps_theta(x^(k), k, c_t)|^2 (dnd)
//   kHeadRmse   the same samples, the RMSE of the linear head's position (vint; backprop_kf's z_t as the
//               sensor pretraining before stage 3; piecewise_kf, which then fits R and Q: fit_after_training)
//   kRollout    (stage 3, backpropagation through time over train.bptt_windows windows of train.bptt_window
//               steps, each from the truth at its first frame) the MSE of the method's filter's own
//               recursion, DiskRollout::rollout (the DnD filter with its K-step update, the Kalman filter, the
//               LSTM and the transformer)
// Positions enter every loss divided by disk.data.position_scale.
#pragma once

#include <ATen/core/Generator.h>

#include <memory>

#include "datasets/disk_dataset.h"
#include "models/disk_model.h"
#include "src/filters/disk_methods.h"
#include "train/trainer.h"

namespace dnd::train {

// Teacher-forcing priors for the samples t = t0 .. T-1 of a trajectory (docs/design.md §5), pixels
// (T - t0, 2): stage 1 x_bar_t = x*_t; stage 2 x_bar_t0 = x*_t0, then x_bar_t = x_bar_{t-1} + v if occluded
// at t-1, else x*_{t-1} + v (ConstantVelocity::through_occlusions). The prior enters as a heatmap in the
// rows of `teacher_forcing_heatmap_rows`; elsewhere frame t fills the slot.
torch::Tensor teacher_forcing_positions(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                        int64_t stage);

// `prior` (S, 2) pixels for the samples t = t0 .. T-1 with N(0, noise^2) added per axis in the rows where the
// target is visible at t (disk.prior_noise_std, stage 2); the occluded rows are returned unchanged. The noise
// is this rank's rows of a draw for the shard's global batch (one (S, 2) block per rank).
torch::Tensor perturb_visible_priors(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                     const torch::Tensor& prior, double noise, at::Generator& generator,
                                     const BatchShard& shard = {});

// The samples (rows 0 .. T-1-t0 for t = t0 .. T-1, int64) whose last slot holds the prior's heatmap: those where
// the target is occluded at t, or in stage 2 with `heatmap_always` (disk.stage2_heatmap_always) every sample.
torch::Tensor teacher_forcing_heatmap_rows(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                           int64_t stage, bool heatmap_always);

class DiskTask : public TrainingTask {
 public:
  explicit DiskTask(const Config& config);  // seeds LibTorch, builds the model, opens the train split

  torch::nn::Module& model() override { return *model_; }
  int64_t batch_size() const override { return samples_per_step_; }
  void start_at(int64_t step) override;
  torch::Tensor loss(at::Generator& generator, const BatchShard& shard) override;
  // Data-parallel: step s of rank r of N trains on trajectory s·N + r of the epochs' orders.
  bool trains_data_parallel() const override { return true; }
  std::shared_ptr<torch::nn::Module> make_model_copy() const override;
  TensorMap fit_after_training(torch::nn::Module& model) override;
  // The Backprop KF's learned Q (q_std_x, q_std_y in px, q_std_vx, q_std_vy in px per frame) and the largest
  // |weight| of its R head (r_weight_max); nothing for the other methods.
  MetricRow monitored_values() override;

 private:
  datasets::DiskTrajectory next_trajectory(const BatchShard& shard);
  torch::Tensor teacher_forcing_loss(const datasets::DiskTrajectory& t, at::Generator& generator,
                                     const BatchShard& shard);
  torch::Tensor bptt_loss(const datasets::DiskTrajectory& t, at::Generator& generator, const BatchShard& shard);
  // The windows of stage 3: start times (windows,) int64 in [t0, T - window].
  torch::Tensor window_starts(const datasets::DiskTrajectory& t, at::Generator& generator,
                              const BatchShard& shard) const;

  Config config_;
  torch::Device device_;
  models::DiskModel model_{nullptr};
  std::unique_ptr<datasets::DiskSequenceReader> reader_;
  std::unique_ptr<datasets::DiskTrajectoryStream> stream_;
  filters::DiskLoss loss_ = filters::DiskLoss::kNone;  // of the method in this stage
  int64_t step_ = 0, epoch_ = -1, stream_ranks_ = 1;
  int64_t samples_per_step_ = 0;
};

}  // namespace dnd::train
