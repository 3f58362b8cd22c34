// Task "kitti": the DnD filter of the paper's KITTI visual-odometry experiment (design.md decision 10), the
// two references it is compared with, and its training stages.
//
// State (x, y, theta, v, omega) in m, m, rad, m/s, rad/s. Each filter step t:
//   x_hat_t = unicycle(x_{t-1})        pose advanced by v, omega over kitti.data.dt; v, omega kept
//   f_t     = sensor CNN(image_t, image_t - image_{t-1})
//   (v, omega)_t = K reverse-diffusion steps of the U-Net conditioned on concat(f_t, normalised x_hat_t)
//   x_t     = (pose of x_hat_t, (v, omega)_t)
// The references use the same recursion with another velocity source: the sensor alone takes the CNN's
// velocity head, dead reckoning keeps the initial velocities.
#pragma once

#include <ATen/core/Generator.h>

#include <memory>
#include <string>
#include <vector>

#include "datasets/kitti_dataset.h"
#include "models/dnd_kitti.h"
#include "src/core/filter_interfaces.h"
#include "train/trainer.h"

namespace dnd::train {

// The unicycle process model (reference_kitti.md section 2.4, angles in rad): states (B, 5) -> (B, 5),
// x += v dt cos(theta), y += v dt sin(theta), theta = wrap(theta + omega dt), v and omega unchanged.
torch::Tensor unicycle_predict(const torch::Tensor& state, double dt);

// Where a KITTI filter's velocities come from.
enum class KittiVelocitySource { kDiffusion, kSensorHead, kDeadReckoning };

// The KITTI filters: DnD (kDiffusion), the sensor alone (kSensorHead) and the process model alone
// (kDeadReckoning, which reads no observation). Observations are raw (B, 6, H, W) float32 (see
// KittiTrajectory::observations); the model normalises them with its stored statistics.
class KittiFilter : public Filter {
 public:
  // `model` is used in eval mode without gradients; `generator` draws the diffusion noise.
  KittiFilter(models::DndKitti model, Config config, KittiVelocitySource source, at::Generator generator);

  // initial_state (B, 5): the ground-truth state of the window's first sample. Snapshots the U-Net's
  // weights for fast sampling (models/unet_inference.h): the weights must not change during a sequence.
  void reset(const torch::Tensor& initial_state) override;
  // observation (B, 6, H, W) of the next sample -> its state estimate (B, 5).
  torch::Tensor step(const torch::Tensor& observation) override;
  // observations (T, B, 6, H, W) -> (T, B, 5): the sensor encodes all T x B observations in one batch first,
  // then the recursion runs; equals `step` over the same observations with the same generator state.
  torch::Tensor run(const torch::Tensor& observations, const torch::Tensor& initial_state) override;

 private:
  torch::Tensor velocities(const torch::Tensor& feature, const torch::Tensor& predicted);
  torch::Tensor advance(const torch::Tensor& feature);  // one recursion step from encoded features

  models::DndKitti model_;
  Config config_;
  KittiVelocitySource source_;
  at::Generator generator_;
  torch::Device device_;
  std::unique_ptr<models::UnetInference> unet_;  // snapshot of the U-Net for sampling, built at reset
  torch::Tensor state_;
};

// Stage-2 teacher-forcing prior, normalised (B, 5): the process model applied to the ground truth of the
// previous sample where `use_truth` (B,) bool is set, else zeros (the normalised "no information" state).
torch::Tensor teacher_forcing_prior(models::DndKitti& model, const torch::Tensor& previous_truth,
                                    const torch::Tensor& use_truth, double dt);

// Training on the training sequences of fold kitti.data.fold, as config.train.stage says:
//   0: sensor pretraining, MSE of the velocity head on the normalised (v, omega) of random samples;
//   1: teacher forcing with a zero prior (design.md decision 10);
//   2: teacher forcing with the ground-truth prior with probability kitti.prior_ground_truth_probability
//      (plus N(0, kitti.prior_noise_std^2) in normalised units when that is > 0), else the zero prior;
//   3: backpropagation through time over train.bptt_windows training windows per step (kitti.data.train_window
//      samples, starts every train_stride), each step K reverse-diffusion steps with reparameterised noise,
//      the next step predicted from the sampled state.
// The normalisation statistics are computed on the training trajectories at construction.
class KittiTask : public TrainingTask {
 public:
  explicit KittiTask(const Config& config);

  torch::nn::Module& model() override { return *model_; }
  int64_t batch_size() const override;
  torch::Tensor loss(at::Generator& generator) override;
  std::vector<MetricRow> evaluate(torch::nn::Module&, at::Generator&) override { return {}; }  // see eval/
  std::shared_ptr<torch::nn::Module> make_model_copy() const override;

  const std::vector<datasets::KittiTrajectory>& trajectories() const { return train_; }

 private:
  // Draws `count` (trajectory, index) pairs uniformly among index in [first, L - span]: (count, 2) int64.
  torch::Tensor draw_samples(int64_t count, int64_t first, int64_t span, at::Generator& generator) const;
  torch::Tensor gather_observations(const torch::Tensor& samples, int64_t offset) const;  // (B, 6, H, W)
  torch::Tensor gather_states(const torch::Tensor& samples, int64_t offset) const;        // (B, 5)
  torch::Tensor sensor_loss(at::Generator& generator);
  torch::Tensor teacher_forcing_loss(at::Generator& generator);
  torch::Tensor bptt_loss(at::Generator& generator);

  Config config_;
  torch::Device device_;
  models::DndKitti model_{nullptr};
  std::vector<datasets::KittiTrajectory> train_;
  std::vector<datasets::KittiWindow> windows_;  // stage 3
};

}  // namespace dnd::train
