// Task "disk": the DnD filter of the paper's disk-tracking experiment, and its three training stages.
//
// State: the target position (x, y) in pixels. Process model: x_hat_t = x_{t-1} + v with v the sequence's
// constant velocity (given, as in the reference). Sensor + fusion: ViNT over the frames t-6, t-4, t-2, t
// and a heatmap of x_hat_t as the last token (with disk.condition_on_prior, x_hat_t / position_scale is
// also appended to ViNT's output). Update: K reverse-diffusion steps of the U-Net conditioned on that;
// the estimate is row 0 of the sample times disk.data.position_scale.
#pragma once

#include <ATen/core/Generator.h>

#include <deque>
#include <memory>

#include "datasets/disk_dataset.h"
#include "models/dnd_disk.h"
#include "src/core/filter_interfaces.h"
#include "src/core/side_thread.h"
#include "train/trainer.h"

namespace dnd::train {

// One filter update from already encoded frames: tokens of the context frames (B, C+1, E) and the prior
// x_hat (B, 2) pixels -> estimate (B, 2) pixels. The heatmap is binary (rounded centre) or, with
// `soft_heatmap`, differentiable in the prior; gradients flow when the caller records them.
torch::Tensor dnd_disk_update(models::DndDisk& model, const Config& config, const torch::Tensor& frame_tokens,
                              const torch::Tensor& prior, bool soft_heatmap, at::Generator& generator);

// The DnD filter for the disk task (inference). Frames arrive from t = 0; the first estimate is made at
// t0 = disk.data.context_frames * frame_spacing (the reference's t = 6), from the initial state given to
// reset.
class DiskDndFilter : public Filter {
 public:
  // `model` is used in eval mode under NoGradGuard; `generator` draws the sampling noise. The U-Net runs as
  // a UnetInference snapshot taken at every reset: the weights must not change during a sequence.
  // With `encode_beside`, and where LibTorch runs one intra-op thread (runtime.threads: 1), a step encodes
  // the heatmap on a SideThread while it encodes the frame (the same numbers up to float rounding; faster
  // at batch 1 on two cores); otherwise both go through the encoder in one call.
  DiskDndFilter(models::DndDisk model, Config config, at::Generator generator, bool encode_beside = false);

  // initial_state (B, 4): [x, y, vx, vy] at t0 (pixels, pixels/frame); clears the frame cache.
  void reset(const torch::Tensor& initial_state) override;
  // frame (B, 3, S, S) uint8 RGB -> (B, 2) pixels: the estimate for t >= t0, the initial position before.
  // Each frame is encoded once, together with the prior's heatmap (one encoder call of 2B images, or two
  // calls side by side); its token is reused while it stays in the context window.
  torch::Tensor step(const torch::Tensor& frame) override;
  // frames (T, B, 3, S, S) -> estimates for t = t0 .. T-1, (T - t0, B, 2): reset, then `step` over the
  // frames (frames and heatmaps are encoded in the same batches as online, so both give the same numbers).
  torch::Tensor run(const torch::Tensor& frames, const torch::Tensor& initial_state) override;
  // As `run`, with the prior of frame t taken from priors[t] (priors (T, B, 2) pixels; rows before t0 are
  // not used) instead of the process model's: the paper's "with gt" ablation passes the true positions.
  torch::Tensor run_with_priors(const torch::Tensor& frames, const torch::Tensor& initial_state,
                                const torch::Tensor& priors);

  int64_t first_time() const;
  // Images passed through the ViNT encoder since construction: frames, and prediction heatmaps.
  int64_t frames_encoded() const { return frames_encoded_; }
  int64_t heatmaps_encoded() const { return heatmaps_encoded_; }
  bool encodes_beside() const { return side_ != nullptr; }

 private:
  torch::Tensor context_tokens(int64_t t);  // (B, C+1, E) from the cache

  models::DndDisk model_;
  Config config_;
  at::Generator generator_;
  torch::Device device_;
  std::unique_ptr<models::UnetInference> unet_;  // the U-Net at the weights of the last reset
  std::unique_ptr<SideThread> side_;              // set when the heatmap is encoded beside the frame
  torch::Tensor prior_, velocity_;
  std::deque<torch::Tensor> cache_;  // tokens of the last window frames, oldest first
  int64_t time_ = 0;
  int64_t frames_encoded_ = 0, heatmaps_encoded_ = 0;
};

// Priors of teacher forcing for the samples t = t0 .. T-1 of a trajectory (design.md decisions 1-2), pixels:
//   stage 1: x_bar_t = x*_t;
//   stage 2: x_bar_t0 = x*_t0, then x_bar_t = x_bar_{t-1} + v if occluded at t-1, else x*_{t-1} + v.
// The prior enters as a heatmap in the rows of `teacher_forcing_heatmap_rows`; elsewhere frame t fills the slot
// (and, with disk.condition_on_prior, the prior in the condition is zero there).
torch::Tensor teacher_forcing_prior(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                    int64_t stage);

// `prior` (S, 2) pixels for the samples t = t0 .. T-1 with N(0, noise^2) added per axis in the rows where the
// target is visible at t (disk.prior_noise_std, stage 2); the occluded rows are returned unchanged.
torch::Tensor perturb_visible_priors(const datasets::DiskTrajectory& trajectory, int64_t first_time,
                                     const torch::Tensor& prior, double noise, at::Generator& generator);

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
  torch::Tensor loss(at::Generator& generator) override;
  std::vector<MetricRow> evaluate(torch::nn::Module&, at::Generator&) override { return {}; }  // see eval/
  std::shared_ptr<torch::nn::Module> make_model_copy() const override;

 private:
  datasets::DiskTrajectory next_trajectory();
  torch::Tensor teacher_forcing_loss(const datasets::DiskTrajectory& t, at::Generator& generator);
  torch::Tensor bptt_loss(const datasets::DiskTrajectory& t, at::Generator& generator);

  Config config_;
  torch::Device device_;
  models::DndDisk model_{nullptr};
  std::unique_ptr<datasets::DiskSequenceReader> reader_;
  std::unique_ptr<datasets::DiskTrajectoryStream> stream_;
  int64_t step_ = 0, epoch_ = -1;
  int64_t samples_per_step_ = 0;
};

}  // namespace dnd::train
