// Exponential moving average of a module's weights (diffusers 0.11 EMAModel semantics, as the reference):
//   decay(n) = 0                                         if n - update_after_step - 1 <= 0
//            = clamp(1 - (1 + m / inv_gamma)^-power, min_decay, max_decay), m = n - update_after_step - 1
// where n counts the updates done before this one. Parameters are averaged, buffers copied.
#pragma once

#include <torch/nn/module.h>

#include <cstdint>

#include "src/core/checkpoint.h"
#include "src/core/config.h"

namespace dnd {

class Ema {
 public:
  // Starts from a copy of `model`'s current weights.
  Ema(const EmaConfig& config, const torch::nn::Module& model);

  static double decay_at(const EmaConfig& config, int64_t update_count);

  // Folds `model`'s weights in (call after each optimiser step).
  void update(const torch::nn::Module& model);

  // Copies the averaged weights into `target` (same architecture).
  void copy_to(torch::nn::Module& target) const;

  const TensorMap& weights() const { return weights_; }
  int64_t update_count() const { return update_count_; }
  // Restores a saved average (from a checkpoint); names are checked against the current weights.
  void restore(const TensorMap& weights, int64_t update_count, const std::string& source);

 private:
  EmaConfig config_;
  TensorMap weights_;
  int64_t update_count_ = 0;
};

}  // namespace dnd
