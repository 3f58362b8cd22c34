// The DnD filter of the KITTI task (docs/design.md §9) and the sensor alone.
//
// State (x, y, theta, v, omega) in m, m, rad, m/s, rad/s. Each filter step t:
//   x_hat_t = unicycle(x_{t-1})        pose advanced by v, omega over kitti.data.dt; v, omega kept
//   f_t     = sensor CNN(image_t, image_t - image_{t-1})
//   (v, omega)_t = K reverse-diffusion steps of the U-Net conditioned on concat(f_t, normalised x_hat_t)
//   x_t     = (pose of x_hat_t, (v, omega)_t)
// The sensor alone takes the CNN's velocity head instead of the diffusion update.
#pragma once

#include <ATen/core/Generator.h>

#include <memory>
#include <string>

#include "models/kitti_model.h"
#include "models/fast/unet_inference.h"
#include "src/core/config.h"
#include "src/filters/filter.h"
#include "src/filters/kitti_filter_math.h"
#include "src/filters/process_models.h"

namespace dnd::filters {

// Where a KITTI filter's velocities come from.
enum class KittiVelocitySource { kDiffusion, kSensorHead };

// The KITTI filters that read the observations: DnD (kDiffusion) and the sensor alone (kSensorHead); the
// process model alone is DeadReckoning with Unicycle (src/filters/dead_reckoning.h). Observations are raw
// (B, 6, H, W) float32 (see KittiTrajectory::observations); the model normalises them with its statistics.
class KittiDndFilter : public Filter {
 public:
  // `model` is used in eval mode without gradients; `generator` draws the diffusion noise.
  KittiDndFilter(models::KittiModel model, Config config, KittiVelocitySource source, at::Generator generator);
  std::string name() const override { return source_ == KittiVelocitySource::kDiffusion ? "dnd" : "sensor"; }

  // initial_state (B, 5): the ground-truth state of the window's first sample. Snapshots the U-Net's
  // weights for fast sampling (models/fast/unet_inference.h): the weights must not change during a sequence.
  void reset(const torch::Tensor& initial_state) override;
  // observation (B, 6, H, W) of the next sample -> its state estimate (B, 5); with diffusion.belief_samples
  // N > 0 (DnD) also N particles (B, N, 5): the predicted pose with N more reverse-diffusion samples of
  // (v, omega), drawn with their own generator (the estimate is unchanged).
  Belief step(const torch::Tensor& observation) override;
  bool has_belief() const override;
  // observations (T, B, 6, H, W) -> (T, B, 5): the sensor encodes all T x B observations in one batch first,
  // then the recursion runs; equals `step` over the same observations with the same generator state.
  torch::Tensor run(const torch::Tensor& observations, const torch::Tensor& initial_state) override;

  // Stage 3 (kDiffusion only): the same recursion with gradients over observations (T, B, 6, H, W) raw of
  // samples 1..T from initial_state (B, 5) of sample 0, each step's observations encoded as the filter
  // encodes them online, K reverse-diffusion steps of a differentiable U-Net snapshot (built once per call)
  // with reparameterised noise from `generator`; the next prediction starts from the sampled state. The model
  // stays in the caller's mode. Returns the means and the normalised velocities.
  KittiRollout rollout(const torch::Tensor& observations, const torch::Tensor& initial_state,
                       at::Generator& generator);

 private:
  torch::Tensor velocities(const torch::Tensor& feature, const torch::Tensor& predicted);
  // One recursion step from encoded features; fills belief->particles where has_belief().
  torch::Tensor advance(const torch::Tensor& feature, Belief* belief = nullptr);

  models::KittiModel model_;
  Config config_;
  KittiVelocitySource source_;
  at::Generator generator_;
  at::Generator belief_generator_;  // diffusion.belief_samples' noise
  torch::Device device_;
  std::unique_ptr<models::UnetInference> unet_;  // snapshot of the U-Net for sampling, built at reset
  Unicycle process_;
  torch::Tensor state_;
};

}  // namespace dnd::filters
