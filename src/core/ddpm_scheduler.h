// DDPM noise schedule, forward noising and the reverse step: the update step's diffusion process.
// Matches diffusers 0.11 DDPMScheduler as the reference configures it (docs/design.md §2):
// epsilon prediction, fixed-small variance, optional clipping of the predicted x0, all K steps.
// diffusion.sampler = ddim replaces the reverse step by DDIM's with eta = 0 (Song et al. 2021) on the same K
// steps: x_{k-1} = sqrt(abar_{k-1}) x0 + sqrt(1 - abar_{k-1}) eps, eps re-derived from the clipped x0, no noise.
//
// Index convention: k = 0..K-1 (k = K-1 is the noisiest). alphas_cumprod[k] = prod_{i<=k} (1 - beta_i).
// All operations are differentiable torch ops; noise is passed in by the caller, so a sampling run is
// repeated exactly by repeating the noise (see DiffusionUpdate, which draws it from its own generator).
#pragma once

#include <torch/types.h>

#include <cstdint>

#include "src/core/config.h"

namespace dnd {

class DdpmScheduler {
 public:
  explicit DdpmScheduler(const DiffusionConfig& config);

  int64_t num_steps() const { return num_steps_; }
  // (K,) float32 on the CPU.
  const torch::Tensor& betas() const { return betas_; }
  const torch::Tensor& alphas() const { return alphas_; }
  const torch::Tensor& alphas_cumprod() const { return alphas_cumprod_; }

  // Standard deviation of the noise the reverse step from k adds: sqrt(max(beta~_k, 1e-20)) with
  // beta~_k = (1 - abar_{k-1}) / (1 - abar_k) * beta_k; 0 for k = 0 (no noise is added there).
  double sigma(int64_t k) const;

  // x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) noise.
  // x0, noise: (B, ...) same shape; timesteps: (B,) int64 on any device, values in [0, K).
  torch::Tensor add_noise(const torch::Tensor& x0, const torch::Tensor& noise,
                          const torch::Tensor& timesteps) const;

  // x0 predicted from x_k and the predicted noise, clipped to [-clip_range, clip_range] when configured.
  torch::Tensor predict_x0(const torch::Tensor& eps_pred, int64_t k, const torch::Tensor& sample) const;

  // Whether the reverse step adds noise (ddpm) or not (ddim); step() ignores `noise` when it does not.
  bool adds_noise() const { return !deterministic_; }

  // One reverse step x_k -> x_{k-1}: posterior mean from the (clipped) x0 plus sigma(k) * noise (ddpm), or
  // DDIM's deterministic step (ddim). eps_pred, sample, noise: same shape. `noise` is ignored (may be
  // undefined) for k = 0, where the result is the clipped x0 itself, and by ddim.
  torch::Tensor step(const torch::Tensor& eps_pred, int64_t k, const torch::Tensor& sample,
                     const torch::Tensor& noise) const;

 private:
  double alpha_cumprod_at(int64_t k) const;  // abar_k, with abar_{-1} = 1

  int64_t num_steps_;
  bool clip_sample_;
  bool deterministic_;
  double clip_range_;
  torch::Tensor betas_, alphas_, alphas_cumprod_;
  std::vector<double> alphas_cumprod_values_;  // the float32 values, for scalar maths in step()
};

}  // namespace dnd
