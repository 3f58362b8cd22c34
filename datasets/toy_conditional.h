// A toy conditional distribution with known moments, used to check that the diffusion update learns:
//   c ~ U[cond_low, cond_high]
//   x | c = mean(c) + s * mode_offset + mode_std * n,  s = +-1 with equal probability, n ~ N(0, 1)
//   mean(c) = mean_offset + mean_slope * c
// so E[x | c] = mean(c) and Std[x | c] = sqrt(mode_offset^2 + mode_std^2).
#pragma once

#include <ATen/core/Generator.h>
#include <torch/types.h>

#include "src/core/config.h"

namespace dnd::datasets {

struct ToyBatch {
  torch::Tensor cond;  // (B, 1)
  torch::Tensor x;     // (B, 1)
};

double toy_mean(const ToyConfig& config, double c);
double toy_std(const ToyConfig& config);

// Fraction of `x` (any shape) within 2 mode_std of one of the two modes at condition c.
double toy_mode_fraction(const ToyConfig& config, double c, const torch::Tensor& x);

// B draws of (c, x) from the CPU generator.
ToyBatch draw_toy_batch(const ToyConfig& config, int64_t batch, at::Generator& generator);

}  // namespace dnd::datasets
