// GroupNorm followed by Swish (x * sigmoid(x)) in one pass over a channels-last map, for inference on the
// CPU: EfficientNet-B0 applies this pair 31 times per image (and GroupNorm alone 16 times), and at batch 1
// LibTorch's two ops cost about as much as the network's depthwise convolutions.
//
//   x (B, C, H, W) float32, channels-last contiguous, on the CPU; norm a GroupNorm of C channels (affine)
//   -> (B, C, H, W) channels-last: GroupNorm(x), then Swish where `swish`; with `channel_means`, also the
//   output's mean over space per channel (B, C, 1, 1), the squeeze of a squeeze-and-excitation that follows.
//
// Statistics are accumulated in double; the exponential is Cephes' polynomial (relative error ~2 ulp). The
// result equals LibTorch's GroupNorm + SiLU to ~3e-6 on unit-scale inputs (tests/models/test_group_norm_swish.cpp).
// No autograd: `fused_group_norm_applies` says when a caller may use it instead of the two modules.
#pragma once

#include <torch/nn/modules/normalization.h>
#include <torch/types.h>

namespace dnd::models {

// Whether group_norm_swish may replace the modules here: no gradient recorded, x a float32 channels-last
// CPU tensor of 4 dimensions, the norm's weights float32 on the CPU.
bool fused_group_norm_applies(const torch::Tensor& x, const torch::nn::GroupNorm& norm);

torch::Tensor group_norm_swish(const torch::Tensor& x, const torch::nn::GroupNorm& norm, bool swish,
                               torch::Tensor* channel_means = nullptr);

}  // namespace dnd::models
