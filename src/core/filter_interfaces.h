// The parts of a recursive Bayesian filter (design.md "Interfaces"). Tensors are time-major: a sequence
// is (T, B, ...), one time step is (B, ...). D = state dimension, F = feature width, C = condition width.
//
// Each time step t of the DnD filter:
//   x_hat_t = ProcessModel::predict(x_{t-1})          (B, D) -> (B, D)
//   f_t     = SensorModel::encode(o_t)                (B, ...) -> (B, F)
//   c_t     = Fusion::fuse(f_t, x_hat_t)               -> (B, C)
//   x_t     = models::DiffusionUpdate::sample(c_t)    K reverse-diffusion steps of the U-Net (the update)
// A Filter strings these together; every baseline implements Filter too, so evaluation and benchmarks
// treat them alike.
#pragma once

#include <torch/types.h>

#include <vector>

#include "src/core/check.h"

namespace dnd {

class ProcessModel {
 public:
  virtual ~ProcessModel() = default;
  // x_prev (B, D) -> predicted state (B, D).
  virtual torch::Tensor predict(const torch::Tensor& x_prev) = 0;
};

class SensorModel {
 public:
  virtual ~SensorModel() = default;
  // One time step's observation (B, ...) -> feature (B, F).
  virtual torch::Tensor encode(const torch::Tensor& observation) = 0;
};

class Fusion {
 public:
  virtual ~Fusion() = default;
  // feature (B, F), predicted state (B, D) -> condition (B, C).
  virtual torch::Tensor fuse(const torch::Tensor& feature, const torch::Tensor& x_pred) = 0;
};

class Filter {
 public:
  virtual ~Filter() = default;
  // Starts a new sequence from an initial belief (B, D) (the state estimate at the first time step).
  virtual void reset(const torch::Tensor& initial_state) = 0;
  // Consumes observation o_t (B, ...) and returns the estimate x_t (B, D). Work done for earlier steps
  // (e.g. encoding a frame that stays in the context window) is not redone.
  virtual torch::Tensor step(const torch::Tensor& observation) = 0;
  // Offline over a whole sequence (T, B, ...) -> estimates (T, B, D); equals T calls of `step` after
  // `reset(initial_state)` with the same noise. The default does exactly that; a filter may batch the
  // parts that do not depend on the recursion.
  virtual torch::Tensor run(const torch::Tensor& observations, const torch::Tensor& initial_state) {
    DND_CHECK(observations.dim() >= 2, "Filter::run: observations must be (T, B, ...), got ",
              observations.sizes());
    reset(initial_state);
    std::vector<torch::Tensor> estimates;
    estimates.reserve(static_cast<size_t>(observations.size(0)));
    for (int64_t t = 0; t < observations.size(0); ++t) estimates.push_back(step(observations[t]));
    return torch::stack(estimates, 0);
  }
};

}  // namespace dnd
