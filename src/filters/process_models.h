// Process models: the prediction step x_hat_t = f(x_{t-1}) of every filter, of the teacher-forcing priors,
// of dead reckoning and of the evaluation's references. One class per task.
#pragma once

#include <torch/types.h>

#include <cstdint>

namespace dnd::filters {

class ProcessModel {
 public:
  virtual ~ProcessModel() = default;
  // x_{t-1} (B, D) -> x_hat_t (B, D).
  virtual torch::Tensor predict(const torch::Tensor& state) const = 0;
  virtual int64_t state_dim() const = 0;
};

// The disk task (the paper's x_hat_{t+1} = x_t + v, one frame per step): state (x, y, vx, vy) in pixels and
// pixels/frame; the velocity is constant.
class ConstantVelocity : public ProcessModel {
 public:
  torch::Tensor predict(const torch::Tensor& state) const override;  // (B, 4) -> (B, 4)
  int64_t state_dim() const override { return 4; }
  // The position alone: position (B, 2) + velocity (B, 2) -> (B, 2).
  static torch::Tensor predict_position(const torch::Tensor& position, const torch::Tensor& velocity);
  // A of x_t = A x_{t-1}: (4, 4) float32, [[I, I], [0, I]].
  static torch::Tensor transition_matrix();
  // Dead reckoning from the truth wherever the target is visible (the stage-2 teacher-forcing prior, and the
  // evaluation's occlusion reference): truth (T, 2) pixels, velocity (2,), occluded (T,) bool ->
  // (T, 2) with row 0 = truth[0] and row t = (occluded[t-1] ? row t-1 : truth[t-1]) + velocity.
  static torch::Tensor through_occlusions(const torch::Tensor& truth, const torch::Tensor& velocity,
                                          const torch::Tensor& occluded);
};

// The KITTI task (unicycle; angles in rad): state (x, y, theta, v, omega) (B, 5) -> (B, 5),
// x += v dt cos(theta), y += v dt sin(theta), theta = wrap(theta + omega dt), v and omega unchanged.
class Unicycle : public ProcessModel {
 public:
  explicit Unicycle(double dt) : dt_(dt) {}
  torch::Tensor predict(const torch::Tensor& state) const override;
  int64_t state_dim() const override { return 5; }
  double dt() const { return dt_; }

 private:
  double dt_;
};

}  // namespace dnd::filters
