// EfficientNet-B0 (EfficientNet-PyTorch 0.7.1) with every BatchNorm replaced by GroupNorm(C/16, C, eps 1e-5),
// as the DnDFilter code builds it for the ViNT observation encoder. Parameter names equal the official state
// dict (`_conv_stem`, `_bn0`, `_blocks.N._expand_conv`, ..., `_conv_head`, `_bn1`, `_fc`), so weights trained
// in Python load strictly. The classifier `_fc` (Linear 1280 -> 1000) is never used here; it is kept so that
// official state dicts load and the parameter count is the official 5,288,548.
//
//   forward(x)         x (B, in_channels, H, W) -> features (B, 1280, H/32, W/32)  (extract_features; each of
//                      the 5 stride-2 stages maps a size n to floor(n/2))
//   forward_pooled(x)  x (B, in_channels, H, W) -> (B, 1280): features averaged over space (no dropout, no
//   _fc)
//
// Layout: stem Conv 3x3/s2 -> 32, GroupNorm, Swish; 16 MBConv blocks (see kBlocks in the source); head Conv
// 1x1
// -> 1280, GroupNorm, Swish. Swish(x) = x * sigmoid(x). Map sizes for a 128x128 input: stem 64, then per
// stage 64, 32, 16, 8, 8, 4, 4; the head is 1280x4x4.
//
// Padding is TF "SAME" fixed at construction for a 224x224 image, exactly as the official module does it (it
// keeps that padding for every input size): stride-1 convs pad (k-1)/2 on each side; stride-2 convs pad
// (top/left, bottom/right) = ((k-2)/2, k-2-(k-2)/2), i.e. (0,1) for k=3 and (1,2) for k=5. For inputs whose
// stride-2 maps are all even (e.g. 128x128, 224x224, any multiple of 32) this equals dynamic SAME padding;
// for other sizes it follows the official module, which is what trained weights saw.
//
// Training mode only: drop-connect (stochastic depth) per sample on the residual branch of every block with
// an identity skip, at rate drop_connect_rate * block_index / 16, drawn from the default torch generator.
#pragma once

#include <torch/nn.h>

#include "models/fast/cpu_kernels.h"

#include <cstdint>
#include <vector>

namespace dnd::models {

struct EfficientNetB0Options {
  int64_t in_channels = 3;
  double drop_connect_rate = 0.2;  // the official global default; scaled by block index / number of blocks
};

// One MBConv block as built by EfficientNet-PyTorch (after repeats are expanded).
struct MBConvArgs {
  int64_t kernel_size;
  int64_t stride;
  int64_t expand_ratio;
  int64_t in_filters;
  int64_t out_filters;
  double se_ratio = 0.25;  // of in_filters
};

// GroupNorm with C/16 groups (at least 1), eps 1e-5, affine: DnDFilter's replacement of BatchNorm2d(C).
torch::nn::GroupNorm efficientnet_group_norm(int64_t channels);

// Mobile inverted bottleneck: [1x1 expand, GN, Swish] (absent when expand_ratio is 1), depthwise kxk/stride,
// GN, Swish, squeeze-excite (mean over space, 1x1 reduce with bias, Swish, 1x1 expand with bias, sigmoid
// gate), 1x1 project, GN, then + input when stride is 1 and in == out.
// x (B, in, H, W), drop_connect_rate in [0, 1) -> (B, out, H', W') with H' = H for stride 1, floor(H/2)
// for 2.
struct MBConvBlockImpl : torch::nn::Module {
  explicit MBConvBlockImpl(const MBConvArgs& args);
  torch::Tensor forward(const torch::Tensor& x, double drop_connect_rate);
  // The depthwise conv of x before its padding, in the fastest way for the mode: in inference the hand-written
  // pass of models/fast/cpu_kernels.h where it applies, else F::pad where the padding is asymmetric and the
  // module (through channels-last for 5x5 kernels in training).
  torch::Tensor depthwise(const torch::Tensor& x);

  MBConvArgs args;
  std::vector<int64_t> depthwise_padding;  // F::pad order (left, right, top, bottom)
  DepthwiseTaps depthwise_taps;           // the depthwise weight rearranged for the inference pass
  torch::nn::Conv2d _expand_conv{nullptr};  // null when expand_ratio == 1
  torch::nn::GroupNorm _bn0{nullptr};       // null when expand_ratio == 1
  torch::nn::Conv2d _depthwise_conv{nullptr};
  torch::nn::GroupNorm _bn1{nullptr};
  torch::nn::Conv2d _se_reduce{nullptr};
  torch::nn::Conv2d _se_expand{nullptr};
  torch::nn::Conv2d _project_conv{nullptr};
  torch::nn::GroupNorm _bn2{nullptr};
};
TORCH_MODULE(MBConvBlock);

struct EfficientNetB0Impl : torch::nn::Module {
  static constexpr int64_t kFeatureWidth = 1280;

  explicit EfficientNetB0Impl(const EfficientNetB0Options& options = {});
  torch::Tensor forward(const torch::Tensor& x);         // (B, C, H, W) -> (B, 1280, H/32, W/32)
  torch::Tensor forward_pooled(const torch::Tensor& x);  // (B, C, H, W) -> (B, 1280)

  EfficientNetB0Options options;
  // Eval mode runs channels-last with GroupNorm and Swish fused (models/fast/cpu_kernels.h) where no gradient
  // is recorded; false runs the modules as the official network does (the bench's reference way of stepping).
  bool inference_kernels = true;
  std::vector<int64_t> stem_pad;  // F::pad order (left, right, top, bottom)
  torch::nn::Conv2d _conv_stem{nullptr};
  torch::nn::GroupNorm _bn0{nullptr};
  torch::nn::ModuleList _blocks{nullptr};  // 16 MBConvBlock
  torch::nn::Conv2d _conv_head{nullptr};
  torch::nn::GroupNorm _bn1{nullptr};
  torch::nn::Linear _fc{nullptr};  // unused classifier, kept for strict loading of official state dicts
};
TORCH_MODULE(EfficientNetB0);

// The 16 blocks of EfficientNet-B0 (width and depth multipliers 1), repeats expanded.
std::vector<MBConvArgs> efficientnet_b0_blocks();

}  // namespace dnd::models
