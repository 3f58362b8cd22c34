// The model of a KITTI filter (kitti.method): the sensor CNN every method shares, and for DnD
// (docs/design.md §9) the fusion of its feature with the normalised predicted state and the diffusion update
// that denoises the normalised (v, omega), for the baselines their noise models, likelihood or LSTM
// (models/kitti_baselines.h, docs/design.md §16). The normalisation statistics of the training folds are
// buffers, so they travel with the weights in every checkpoint (and the EMA copy).
//
// Children: `sensor.*` (KittiSensorCnn); DnD `fusion.*` (StateFusion), `noise_pred_net.*` (ConditionalUnet1D);
// a baseline `filter.*` (KittiBaselineHeads).
// Buffers: observation_mean/std (6) for [R, G, B, dR, dG, dB] in 0..255 units, state_mean/std (5) for
// (x, y, theta, v, omega) in m, m, rad, m/s, rad/s.
#pragma once

#include <torch/nn/module.h>

#include <string>
#include <vector>

#include "models/diffusion_update.h"
#include "models/kitti_baselines.h"
#include "models/kitti_cnn.h"
#include "models/state_fusion.h"
#include "src/core/config.h"

namespace dnd::models {

// What a KITTI model holds besides the sensor CNN (its method's entry in src/filters/kitti_methods.h says).
struct KittiParts {
  bool diffusion_update = false;  // DnD: `fusion.*` and `noise_pred_net.*`
  KittiBaselineParts baseline;    // a baseline: `filter.*`
};

struct KittiModelImpl : torch::nn::Module {
  KittiModelImpl(const Config& config, const KittiParts& parts);

  // Sets the normalisation buffers: observation mean/std (6 each) and state mean/std (5 each).
  void set_statistics(const torch::Tensor& observation_mean, const torch::Tensor& observation_std,
                      const torch::Tensor& state_mean, const torch::Tensor& state_std);

  // Raw observations (B, 6, H, W) -> normalised.
  torch::Tensor normalize_observations(const torch::Tensor& observations) const;
  // States (..., 5) physical <-> normalised.
  torch::Tensor normalize_state(const torch::Tensor& state) const;
  // Normalised (v, omega) (..., 2) -> m/s, rad/s.
  torch::Tensor denormalize_velocities(const torch::Tensor& velocities) const;
  torch::Tensor normalize_velocities(const torch::Tensor& velocities) const;

  // Raw observations (B, 6, H, W) -> f_t (B, F).
  torch::Tensor encode(const torch::Tensor& observations);
  // f_t (B, F) and the normalised predicted state (B, 5) -> condition (B, C). Without
  // kitti.condition_on_pose, the state's pose columns (x, y, theta) enter as zeros; with it, shifted by
  // kitti.condition_pose_offset. With kitti.prior_present_flag, `prior_present` (B,) bool (undefined: all
  // true) enters as a sixth state input.
  torch::Tensor condition(const torch::Tensor& feature, const torch::Tensor& normalized_state,
                          const torch::Tensor& prior_present = {});

  KittiSensorCnn sensor{nullptr};
  StateFusion fusion{nullptr};      // DnD
  DiffusionUpdate update{nullptr};  // DnD; registered under "noise_pred_net" through its U-Net
  KittiBaselineHeads heads{nullptr};  // the baselines
  torch::Tensor observation_mean, observation_std, state_mean, state_std;

 private:
  bool condition_on_pose_, prior_present_flag_;
  std::vector<double> pose_offset_;  // m, m, rad
};
TORCH_MODULE(KittiModel);

// Parameter counts of the parts, e.g. "parameters: sensor CNN 532,514 | fusion MLP 0 | U-Net ... | total ...".
std::string kitti_parameter_report(KittiModelImpl& model);

}  // namespace dnd::models
