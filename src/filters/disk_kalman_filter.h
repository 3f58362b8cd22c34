// The Kalman-filter baselines of the disk table, over the state (x, y, vx, vy) in pixels and pixels/frame
// with ConstantVelocity's transition A and H = [I 0] (the position is observed):
//   backprop_kf   (Haarnoja et al. 2016) the sensor head gives z_t and a heteroscedastic R_t through a
//                 Cholesky factor; Q = diag(exp(2 process_noise_log_std)) is learned; trained end to end
//                 through this recursion (stage 3).
//   piecewise_kf  the parts trained apart: z_t from the VinT (w.o. pred) head; R one constant, the second
//                 moment of the sensor's errors on the val split (disk.baseline.pkf_fit_visible_only: on the
//                 frames where the target is visible only); Q from the training split's ground-truth
//                 motion residuals (fit_piecewise_noise; stored in the checkpoint's extra).
// Both: P0 = diag(kf_initial_std^2 (position), kf_initial_velocity_std^2 (velocity)); with disk.baseline.kf_gate
// > 0 a measurement whose innovation_distance exceeds the gate is skipped (the prior stays), the robust
// treatment of occlusions, where the sensor reports a distractor.
// The sensor is ViNT over the context frames (no heatmap): feature f_t (B, E), then output_layer:
// z_t = out[:, 0:2] * position_scale pixels, and for backprop_kf R_t = cholesky_covariance(out[:, 2:5]) px^2
// (with disk.baseline.sensor_head: output_layer is the sensor's Linear(E, 2), R_t from noise_head(f_t)).
// At t0 the initial belief is updated with z_t0; later steps predict first.
#pragma once

#include <string>

#include "models/disk_model.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/filter.h"
#include "src/filters/kalman.h"

namespace dnd::filters {

// The squared Mahalanobis distance of measurements z (B, 2) from the prior's position (B, 4 | B, 4, 4) under
// the innovation covariance H P H^T + R + jitter I (R (2, 2) or (B, 2, 2)): (B,).
torch::Tensor innovation_distance(const Gaussian& prior, const torch::Tensor& z, const torch::Tensor& r, double jitter);

// The recursion on encoded features, differentiable (training) or not (the filter).
class DiskKalmanRecursion {
 public:
  // piecewise_kf needs `fitted` (fit_piecewise_noise's entries); backprop_kf ignores it.
  DiskKalmanRecursion(models::DiskModel model, const Config& config, const TensorMap& fitted = {});
  // initial (B, 4) [x, y, vx, vy].
  void reset(const torch::Tensor& initial);
  // ViNT's feature (B, E) of the current frame's context -> the posterior at this frame.
  Gaussian advance(const torch::Tensor& feature);

 private:
  // Backprop KF: R_t from the head, Q learned; else (Piecewise KF) both fitted.
  bool learned_noise() const { return model_->process_noise_log_std.defined(); }

  models::DiskModel model_;
  Config config_;
  torch::Tensor measurement_covariance_, process_covariance_;  // piecewise_kf
  Gaussian belief_;
  bool started_ = false;
};

// piecewise_kf: {"measurement_covariance": (2, 2) px^2, "process_covariance": (4, 4)} from the val split's
// sensor errors (frames t >= t0) and the train split's residuals x*_t - x*_{t-1} - v (the velocity block
// gets 1e-6, the velocity being constant). Throws when the config has no val split.
TensorMap fit_piecewise_noise(models::DiskModel& model, const Config& config);

class DiskKalmanFilter : public DiskFeatureFilter {
 public:
  DiskKalmanFilter(models::DiskModel model, Config config, const TensorMap& fitted = {});

 private:
  void start(const torch::Tensor& initial_state) override;
  Belief update(const torch::Tensor& feature) override;
  int64_t state_columns() const override { return 4; }
  bool has_belief() const override { return true; }  // mean (B, 4), covariance (B, 4, 4)

  DiskKalmanRecursion recursion_;
};

}  // namespace dnd::filters
