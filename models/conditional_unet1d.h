// Conditional 1-D U-Net that predicts the diffusion noise (diffusion_policy's ConditionalUnet1D).
// Parameter names equal the official state dict, so weights trained in Python load directly.
//
//   sample    (B, H, input_dim)  the noisy sample x^(k), time-major rows (H = horizon)
//   timestep  (B,) int64 or a 0-dim tensor (broadcast to B): diffusion step k
//   cond      (B, global_cond_dim) condition c_t
//   returns   (B, H, input_dim)  predicted noise
//
// Layout for down_dims [d0, d1, ..., dn]: each level has two conditional residual blocks and (except
// the last) a stride-2 Conv1d; two mid blocks; the up path concatenates [x, skip] from the deepest level
// first and upsamples with ConvTranspose1d(4, 2, 1); final Conv1dBlock + 1x1 Conv1d. The skip of level 0
// is computed but unused, as in the original. H must be divisible by 2^(n).
#pragma once

#include <torch/nn.h>

#include <cstdint>
#include <vector>

#include "src/core/config.h"

namespace dnd::models {

// Sinusoidal embedding of the diffusion step: [sin(k f_j), cos(k f_j)], f_j = exp(-j ln(10000)/(dim/2 - 1)).
// (B,) -> (B, dim).
struct SinusoidalStepEmbeddingImpl : torch::nn::Module {
  explicit SinusoidalStepEmbeddingImpl(int64_t dim);
  torch::Tensor forward(const torch::Tensor& steps);
  int64_t dim;
};
TORCH_MODULE(SinusoidalStepEmbedding);

// Conv1d -> GroupNorm -> Mish. (B, in, L) -> (B, out, L). Child "block" = Sequential(conv, norm, mish).
struct Conv1dBlockImpl : torch::nn::Module {
  Conv1dBlockImpl(int64_t in_channels, int64_t out_channels, int64_t kernel_size, int64_t n_groups);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Sequential block{nullptr};
};
TORCH_MODULE(Conv1dBlock);

// Two Conv1dBlocks with FiLM conditioning between them (bias, or scale and bias) and a residual path
// (1x1 conv when the channel count changes). x (B, in, L), cond (B, cond_dim) -> (B, out, L).
struct ConditionalResidualBlock1DImpl : torch::nn::Module {
  ConditionalResidualBlock1DImpl(int64_t in_channels, int64_t out_channels, int64_t cond_dim,
                                 int64_t kernel_size, int64_t n_groups, bool cond_predict_scale);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cond);

  torch::nn::ModuleList blocks{nullptr};
  torch::nn::Sequential cond_encoder{nullptr};  // Mish, Linear(cond_dim, out or 2*out)
  torch::nn::Conv1d residual_conv{nullptr};     // null when in == out (identity)
  int64_t out_channels;
  bool cond_predict_scale;
};
TORCH_MODULE(ConditionalResidualBlock1D);

// Stride-2 Conv1d(3, 2, 1): (B, C, L) -> (B, C, L/2).
struct Downsample1dImpl : torch::nn::Module {
  explicit Downsample1dImpl(int64_t channels);
  torch::Tensor forward(const torch::Tensor& x) { return conv(x); }
  torch::nn::Conv1d conv{nullptr};
};
TORCH_MODULE(Downsample1d);

// ConvTranspose1d(4, 2, 1): (B, C, L) -> (B, C, 2L). The parameters are the transposed convolution's (child
// "conv"); forward computes it as one ordinary Conv1d(3, 1, 1) with 2C outputs, the even and the odd output
// positions, interleaved: the same map, 3-5x faster forward + backward than LibTorch's CPU transposed
// convolution at these lengths.
struct Upsample1dImpl : torch::nn::Module {
  explicit Upsample1dImpl(int64_t channels);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::ConvTranspose1d conv{nullptr};
};
TORCH_MODULE(Upsample1d);

struct ConditionalUnet1DImpl : torch::nn::Module {
  explicit ConditionalUnet1DImpl(const UnetConfig& options);
  torch::Tensor forward(const torch::Tensor& sample, const torch::Tensor& timestep,
                        const torch::Tensor& cond);

  UnetConfig options;
  torch::nn::Sequential diffusion_step_encoder{nullptr};  // embedding, Linear(d, 4d), Mish, Linear(4d, d)
  torch::nn::ModuleList down_modules{nullptr};  // per level: [block, block, Downsample1d or Identity]
  torch::nn::ModuleList mid_modules{nullptr};
  torch::nn::ModuleList up_modules{nullptr};  // per level: [block, block, Upsample1d or Identity]
  torch::nn::Sequential final_conv{nullptr};  // Conv1dBlock, Conv1d(d0, input_dim, 1)
};
TORCH_MODULE(ConditionalUnet1D);

// Number of parameters (elements) of a module, buffers excluded.
int64_t count_parameters(const torch::nn::Module& module);

}  // namespace dnd::models
