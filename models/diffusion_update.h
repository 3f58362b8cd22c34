// The DnD update step: a conditional DDPM whose noise predictor is ConditionalUnet1D.
//
//   loss(x0, cond)   E || eps - eps_theta(x^(k), k, c) ||^2 with k ~ U{0..K-1}, eps ~ N(0, I) per sample
//   sample(cond)     x^(K-1) ~ N(0, I), then K reverse steps k = K-1 .. 0 -> x0 estimate
//
// Shapes: x0 and samples (B, H, D) in normalised units ([-1, 1] when clipping), cond (B, C), with
// H = diffusion.horizon, D = model.unet.input_dim, C = model.unet.global_cond_dim.
// All noise comes from the caller's CPU generator (and is moved to the model's device), so a run with
// the same generator state is repeated exactly on any device. `sample` is differentiable with respect to
// the condition and the weights (reparameterised noise), which stage 3 (BPTT) relies on.
#pragma once

#include <ATen/core/Generator.h>
#include <torch/nn.h>

#include "models/conditional_unet1d.h"
#include "src/core/config.h"
#include "src/core/ddpm_scheduler.h"

namespace dnd::models {

struct DiffusionUpdateImpl : torch::nn::Module {
  DiffusionUpdateImpl(const UnetConfig& unet_config, const DiffusionConfig& diffusion_config);

  torch::Tensor loss(const torch::Tensor& x0, const torch::Tensor& cond, at::Generator& generator);
  torch::Tensor sample(const torch::Tensor& cond, at::Generator& generator);

  int64_t horizon() const { return horizon_; }
  int64_t state_dim() const { return unet->options.input_dim; }
  const DdpmScheduler& scheduler() const { return scheduler_; }

  // Child name "noise_pred_net", as in the official DnD state dict.
  ConditionalUnet1D unet{nullptr};

 private:
  DdpmScheduler scheduler_;
  int64_t horizon_;
};
TORCH_MODULE(DiffusionUpdate);

}  // namespace dnd::models
