// Training paths of EfficientNet-B0 that keep fewer activations alive between the forward and the backward
// pass: each computes one cheap intermediate again in the backward pass instead of keeping it.
//
// Exact: each runs the LibTorch ops, with the arguments, that LibTorch's own derivatives of the replaced
// modules run, so values and gradients equal the modules' to the bit (tests/models/test_cpu_kernels.cpp,
// "recomputed for training"). Any device and dtype; double backward (create_graph) is refused.
#pragma once

#include <torch/nn/modules/normalization.h>
#include <torch/types.h>

namespace dnd::models {

// Swish(GroupNorm(x)). Autograd of the two modules keeps GroupNorm's input (for its own backward) and its
// output (SiLU's input); this keeps the input and GroupNorm's per-group statistics and runs GroupNorm's
// forward once more in the backward pass.
//   x (B, C, ...) with C = norm's channels; norm an affine GroupNorm -> x's shape.
torch::Tensor group_norm_swish_recomputed(const torch::Tensor& x, const torch::nn::GroupNorm& norm);

// conv2d(x * gate, weight) for a 1x1 convolution without bias: a squeeze-and-excitation's gated map into the
// block's projection. Autograd of the two ops keeps x and gate (for the product's backward) and the product
// (for the convolution's); this keeps x and gate and multiplies them again in the backward pass.
//   x (B, C, H, W); gate (B, C, 1, 1); weight (O, C, 1, 1) -> (B, O, H, W).
torch::Tensor gated_pointwise_conv_recomputed(const torch::Tensor& x, const torch::Tensor& gate,
                                              const torch::Tensor& weight);

}  // namespace dnd::models
