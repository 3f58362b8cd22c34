// The E2E smoother of Yi et al. 2021 (the paper's "E2E loss, Vel" and "E2E loss, Pos" rows) on the KITTI
// task: a maximum a posteriori estimate of the whole window x_1..x_T given the known x_0 (the window's first
// ground-truth sample), from the factor graph of
//   dynamics factors  x_t - f(x_{t-1})      (unicycle, wrapped) with a learned constant noise Q
//   vision factors    (v, omega)_t - z_t    the sensor's velocities with its learned heteroscedastic R,
// solved by Gauss-Newton on the dense normal equations (block tridiagonal, float64 Cholesky). Training
// unrolls kitti.baseline.smoother_iterations_train steps from the truth and backpropagates the surrogate loss
// (kitti.baseline.smoother_loss: the velocities or the positions) into the noise models; the sensor stays as
// stage 0 trained it (Yi et al. freeze its velocities). Evaluation starts from the sensor's dead reckoning
// and takes smoother_iterations_eval steps. A smoother sees the whole window: `step` re-solves the window so
// far and returns its last state (so it is causal, though each step costs a solve over the history).
#pragma once

#include <vector>

#include "src/filters/kitti_baseline_filter.h"

namespace dnd::filters {

class KittiSmoother : public KittiBaselineFilter {
 public:
  KittiSmoother(models::KittiModel model, Config config, at::Generator generator);
  bool is_smoother() const override { return true; }

  KittiRollout rollout(const torch::Tensor& features, const torch::Tensor& initial_state, bool training) override;

  // The MAP window from features (T, B, F), x_0 (B, 5) and a starting guess (T, B, 5) of x_1..x_T after
  // `iterations` Gauss-Newton steps: (T, B, 5).
  torch::Tensor solve(const torch::Tensor& features, const torch::Tensor& initial_state, torch::Tensor guess,
                      int64_t iterations);

 protected:
  void begin(const torch::Tensor& initial_state, bool training) override;
  Belief advance(const torch::Tensor& feature) override;

 private:
  torch::Tensor initial_;
  std::vector<torch::Tensor> features_;
};

}  // namespace dnd::filters
