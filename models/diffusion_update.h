// The DnD update step: a conditional DDPM whose noise predictor is ConditionalUnet1D.
//
//   loss(x0, cond)   E || eps - eps_theta(x^(k), k, c) ||^2 with k ~ U{0..K-1}, eps ~ N(0, I) per sample
//                    (diffusion.loss_noise_draws of them per sample, the mean over all); eps_theta runs as
//                    a differentiable snapshot (inference(true)), the module's map to float rounding;
//                    with a BatchShard, x0 and cond are this rank's rows and the noise and steps are drawn
//                    at the global batch size (src/core/batch_shard.h)
//   sample(cond)     x^(K-1) ~ N(0, I), then K reverse steps k = K-1 .. 0 -> x0 estimate
//   sample(frozen, cond)  the same with the noise predicted by `frozen = inference()`, a snapshot of the
//                    U-Net for fast inference (no autograd; same numbers up to float rounding), or by
//                    inference(true), a differentiable one (stage 3: built once per optimiser step)
//   estimate(frozen, cond)  a filter's estimate: the mean of diffusion.estimate_samples such samples, drawn
//                    in one batch (with 1, exactly sample(frozen, cond))
//
// Shapes: x0 and samples (B, H, D) in normalised units ([-1, 1] when clipping), cond (B, C), with
// H = diffusion.horizon, D = model.unet.input_dim, C = model.unet.global_cond_dim.
// All noise comes from the caller's CPU generator (and is moved to the model's device), so a run with
// the same generator state is repeated exactly on any device. `sample` is differentiable with respect to
// the condition and the weights (reparameterised noise), which stage 3 (BPTT) relies on.
#pragma once

#include <ATen/core/Generator.h>
#include <torch/nn.h>

#include <functional>

#include "models/conditional_unet1d.h"
#include "models/fast/unet_inference.h"
#include "src/core/batch_shard.h"
#include "src/core/config.h"
#include "src/core/ddpm_scheduler.h"

namespace dnd::models {

struct DiffusionUpdateImpl : torch::nn::Module {
  DiffusionUpdateImpl(const UnetConfig& unet_config, const DiffusionConfig& diffusion_config);

  torch::Tensor loss(const torch::Tensor& x0, const torch::Tensor& cond, at::Generator& generator,
                     const BatchShard& shard = {});
  torch::Tensor sample(const torch::Tensor& cond, at::Generator& generator);
  torch::Tensor sample(const UnetInference& frozen, const torch::Tensor& cond, at::Generator& generator);
  torch::Tensor estimate(const UnetInference& frozen, const torch::Tensor& cond, at::Generator& generator);
  // The U-Net at its current weights, for this update's horizon and K; rebuild it after the weights change.
  // differentiable: built from the parameters (see UnetInference), else a copy without autograd.
  UnetInference inference(bool differentiable = false);

  int64_t horizon() const { return horizon_; }
  int64_t state_dim() const { return unet->options.input_dim; }
  const DdpmScheduler& scheduler() const { return scheduler_; }

  // Child name "noise_pred_net", as in the official DnD state dict.
  ConditionalUnet1D unet{nullptr};

 private:
  // K reverse steps from noise (B, H, D) on `device`, eps(x, k) predicting the noise.
  torch::Tensor reverse_diffusion(int64_t batch, const torch::Device& device, at::Generator& generator,
                                  const std::function<torch::Tensor(const torch::Tensor&, int64_t)>& eps);

  DdpmScheduler scheduler_;
  int64_t horizon_;
  int64_t estimate_samples_;
  int64_t loss_noise_draws_;
};
TORCH_MODULE(DiffusionUpdate);

}  // namespace dnd::models
