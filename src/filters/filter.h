// The interface every state estimator implements: the DnD filters of both tasks, their baselines and the
// process model alone. Training, evaluation, `dnd table` and `dnd bench` treat them alike through it, and
// each task's method list (src/filters/disk_methods.h, kitti_methods.h) builds any of them by name.
//
// Tensors are time-major: a sequence is (T, B, ...), one time step (B, ...). D is the state dimension of the
// filter's belief. For the disk task columns 0-1 of every mean are the target position (x, y) in pixels
// (a Kalman filter's mean is (x, y, vx, vy)); for KITTI the mean is (x, y, theta, v, omega) in m, m, rad,
// m/s, rad/s.
//
// The contract of `run`, the same for every filter: one row per time index 0..T-1 of the observations.
// Rows t < first_time() hold the initial state given to `reset` (the filter has not updated yet: the disk
// filters need first_time() frames of context); rows t >= first_time() are estimates, and those are what
// evaluation scores. A smoother (is_smoother()) estimates every row of `run` from the whole sequence; its
// `step` is the estimate of the sequence so far, so only the last rows agree.
#pragma once

#include <torch/types.h>

#include <string>

namespace dnd::filters {

// What a filter believes about the state after a step. `mean` is always set; the rest where the filter has
// it: a Kalman filter its covariance, a particle filter its particles and their log weights.
struct Belief {
  torch::Tensor mean{};         // (B, D)
  torch::Tensor covariance{};   // (B, D, D) or undefined
  torch::Tensor particles{};    // (B, N, D) or undefined
  torch::Tensor log_weights{};  // (B, N), log-normalised, or undefined
};

class Filter {
 public:
  virtual ~Filter() = default;
  // The registry name of the method (e.g. "dnd", "backprop_kf", "dead_reckoning").
  virtual std::string name() const = 0;
  // Whether `run` sees the whole sequence (see the contract above).
  virtual bool is_smoother() const { return false; }
  // Whether `step`'s belief carries a covariance or particles besides its mean (eval/belief_scores.h).
  virtual bool has_belief() const { return false; }
  // The first time index whose row of `run` is an estimate (see the contract above).
  virtual int64_t first_time() const { return 0; }
  // Starts a new batch of sequences from the initial state (B, S): disk [x, y, vx, vy] at first_time()
  // (pixels, pixels/frame), KITTI the ground-truth state of the first sample.
  virtual void reset(const torch::Tensor& initial_state) = 0;
  // Consumes observation o_t (B, ...) and returns the belief at t. Work done for earlier steps (encoding a
  // frame that stays in the context window) is not redone.
  virtual Belief step(const torch::Tensor& observation) = 0;
  // Offline over a whole sequence: observations (T, B, ...) -> means (T, B, D), one row per time index.
  // Equals `reset` then T calls of `step` with the same noise (a smoother: at the last row); a filter may
  // batch the parts that do not depend on the recursion.
  virtual torch::Tensor run(const torch::Tensor& observations, const torch::Tensor& initial_state);
};

}  // namespace dnd::filters
