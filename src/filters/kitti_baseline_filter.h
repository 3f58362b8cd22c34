// The KITTI baselines of the paper's Table III as Filters (docs/design.md §16), each over a KittiModel of its
// kitti.method: dEKF, dUKF and dMCUKF (kitti_gaussian_filters.h), dPF-M-lrn (kitti_particle_filter.h),
// LSTM (dy.) and LSTM (uni.) (kitti_lstm_filters.h) and the E2E smoother (kitti_smoother.h).
//
// All share the sensor CNN (observation z = (v, omega) from its velocity head, with the learned noise R),
// the unicycle process model over kitti.data.dt, and start from the ground-truth state of a window's first
// sample. `rollout` is differentiable: training (train/kitti_task.h) backpropagates through it over whole
// windows; `step` and `run` are the Filter contract, without gradients.
#pragma once

#include <ATen/core/Generator.h>

#include <string>

#include "models/kitti_model.h"
#include "src/core/config.h"
#include "src/filters/filter.h"
#include "src/filters/kitti_filter_math.h"
#include "src/filters/process_models.h"

namespace dnd::filters {

class KittiBaselineFilter : public Filter {
 public:
  // `model` is the checkpoint's model (its kitti.method matches the filter); `generator` draws sampling noise.
  KittiBaselineFilter(models::KittiModel model, Config config, at::Generator generator);
  std::string name() const override { return name_of(config_.kitti.method); }

  void reset(const torch::Tensor& initial_state) override;  // (B, 5), the truth of the window's first sample
  Belief step(const torch::Tensor& observation) override;   // (B, 6, H, W) raw -> the belief after it
  torch::Tensor run(const torch::Tensor& observations, const torch::Tensor& initial_state) override;

  // Differentiable over a window: features (T, B, F) of samples 1..T from the model's sensor, initial state
  // (B, 5) of sample 0; `training` selects the training sample counts (kitti.baseline.samples_train).
  virtual KittiRollout rollout(const torch::Tensor& features, const torch::Tensor& initial_state, bool training);

  models::KittiModel& model() { return model_; }

 protected:
  // Starts a window from initial_state (B, 5).
  virtual void begin(const torch::Tensor& initial_state, bool training) = 0;
  // One step from the sensor feature (B, F) of the next sample.
  virtual Belief advance(const torch::Tensor& feature) = 0;

  // The parts every baseline shares, in filter units (m, m, rad, m/s, rad/s):
  // the process model x_{t-1} (..., 5) -> x_hat_t (..., 5): the unicycle plus the learned correction, wrapped
  torch::Tensor process(const torch::Tensor& state);
  // Q: variances (..., 5) of the process noise at x_{t-1} (..., 5)
  torch::Tensor process_variances(const torch::Tensor& state);
  // z (B, 2) from the velocity head and R as variances (B, 2)
  std::pair<torch::Tensor, torch::Tensor> observation(const torch::Tensor& feature);
  // (..., 5) -> the normalised (v, omega) (..., 2)
  torch::Tensor normalized_velocities(const torch::Tensor& state);
  // The initial covariance diag((kitti.baseline.initial_std in filter units)^2): (B, 5, 5)
  torch::Tensor initial_covariance(int64_t batch);

  models::KittiModel model_;
  Config config_;
  at::Generator generator_;
  torch::Device device_;
  Unicycle unicycle_;
  torch::Tensor units_;  // kitti_k_units, (5,)
  bool stepping_ = false;
};

}  // namespace dnd::filters
