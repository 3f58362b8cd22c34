// Hand-vectorised CPU kernels for inference at batch 1, where LibTorch's per-op cost exceeds the arithmetic:
// GroupNorm fused with the activation after it, the snapshot U-Net's matrix-vector product, linear layers of a
// few rows (ViNT's transformer at batch 1) and EfficientNet-B0's depthwise and 1x1 convolutions. No autograd.
// The loops are compiled for AVX-512, AVX2 and the baseline and the best is picked at load time. Statistics
// are accumulated in double; the exponential is Cephes' polynomial (relative error ~2 ulp).
// Tests: tests/models/test_cpu_kernels.cpp.
//
// group_norm_swish: GroupNorm then Swish (x * sigmoid(x)) in one pass over a channels-last map. EfficientNet-B0
// applies this pair 33 times per image (and GroupNorm alone 16 times).
//   x (B, C, H, W) float32, channels-last contiguous, on the CPU; norm a GroupNorm of C channels (affine)
//   -> (B, C, H, W) channels-last: GroupNorm(x), then Swish where `swish`; with `channel_means`, also the
//   output's mean over space per channel (B, C, 1, 1), the squeeze of a squeeze-and-excitation that follows.
//   Equal to GroupNorm + SiLU to ~3e-6 on unit-scale inputs. `fused_group_norm_applies` says when a caller may
//   use it instead of the two modules. At batch 1, where a CoreTeam is current on this thread
//   (src/core/core_team.h), its ranks share the map's rows of pixels (the sums in another order: equal to
//   float rounding).
#pragma once

#include <torch/nn/modules/normalization.h>
#include <torch/types.h>

#include <cstdint>
#include <mutex>
#include <vector>

namespace dnd::models {

// Whether group_norm_swish may replace the modules here: no gradient recorded, x a float32 channels-last
// CPU tensor of 4 dimensions, the norm's weights float32 on the CPU.
bool fused_group_norm_applies(const torch::Tensor& x, const torch::nn::GroupNorm& norm);

torch::Tensor group_norm_swish(const torch::Tensor& x, const torch::nn::GroupNorm& norm, bool swish,
                               torch::Tensor* channel_means = nullptr);

// The U-Net's GroupNorm + Mish for the inference snapshot (models/fast/unet_inference.h), in place, optionally
// followed by a residual block's FiLM: x (B, C, L) float32 contiguous on the CPU. The per-sample FiLM offsets
// of sample b start at offsets + b * batch_stride: C biases, or with_scale C scales then C biases. Mish(z) =
// z tanh(softplus(z)) is computed with one exponential; equal to LibTorch's group_norm + mish (+ FiLM) to ~1e-6.
struct GroupNormParameters {
  int64_t groups = 1;
  double eps = 1e-5;
  torch::Tensor weight, bias;  // (C) float32, contiguous
};
struct FilmOffsets {
  const float* offsets = nullptr;  // nullptr: no FiLM
  int64_t batch_stride = 0;
  bool with_scale = false;
};
void group_norm_mish_(torch::Tensor& x, const GroupNormParameters& norm, const FilmOffsets& film = {});

// The same pass over groups [first_group, last_group) of one sample, on raw memory (the snapshot's forward
// on a CoreTeam gives each rank its own groups): x holds those groups' values, (last_group - first_group) *
// C / groups * L floats from group first_group's first; film_row the sample's FiLM offsets as above or
// nullptr; scratch 4 times as many floats as x. Each value is computed as group_norm_mish_ computes it.
struct GroupNormRows {
  int64_t channels = 0, length = 0, groups = 1;
  double eps = 1e-5;
  const float* gamma = nullptr;  // (C)
  const float* beta = nullptr;   // (C)
};
void group_norm_mish_groups(float* x, const GroupNormRows& norm, int64_t first_group, int64_t last_group,
                            const float* film_row, bool film_scale, float* scratch);

// y = bias + columns^T x for one sample: x (in), columns (in, out) row-major (row j: the response to input j),
// bias (out) or nullptr, y (out). Streams the matrix once, row by row (the sums run in another order than
// BLAS's: equal to float rounding).
void affine_columns(const float* x, const float* columns, const float* bias, float* y, int64_t in, int64_t out);

// linear_for_inference(x, weight, bias) = F::linear(x, weight, bias): x (..., in), weight (out, in), bias (out)
// or undefined -> (..., out). Where few_rows_linear_applies (no gradient recorded, float32 contiguous CPU
// tensors, at most kFewRows rows in x's leading dimensions), one hand-vectorised pass over the weight that
// reads each of its rows once for all rows of x (OpenBLAS repacks the whole weight for every product of so
// few rows: at 6 rows and 256 x 768 1.7 times as slow); otherwise F::linear. The sums run in another order
// than BLAS's: equal to float rounding. Where a CoreTeam is current on this thread (src/core/core_team.h) and
// the product has at least 2^17 multiply-adds, its ranks share the outputs (the same values to the bit).
constexpr int64_t kFewRows = 16;
bool few_rows_linear_applies(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias);
torch::Tensor linear_for_inference(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias);

// pointwise_conv_for_inference(x, weight) = F::conv2d(x, weight): a 1x1 convolution without bias, x (B, C_in,
// H, W), weight (C_out, C_in, 1, 1). Where x is a float32 channels-last CPU map without a gradient to record,
// the product [B H W, C_in] x [C_in, C_out] runs as oneDNN's sgemm (where the build found oneDNN's header;
// else LibTorch's mm), written straight into the channels-last output; at batch 1 with a CoreTeam current on
// this thread (src/core/core_team.h) its ranks share it: by rows of pixels on large maps, by output channels
// on small ones (H W < 64, where each rank would otherwise read the whole weight for a few rows). The sums run
// in the GEMM's order: equal to F::conv2d to float rounding. Elsewhere F::conv2d.
torch::Tensor pointwise_conv_for_inference(const torch::Tensor& x, const torch::Tensor& weight);

// conv_for_inference(x, weight, stride, padding) = F::conv2d(x, weight, {}, stride, padding): a convolution
// without bias and groups, x (B, C_in, H, W), weight (C_out, C_in, k, k). Where x is a float32 channels-last
// CPU map without a gradient to record (and LibTorch has oneDNN), oneDNN's convolution at every batch size, the
// output channels-last: LibTorch 1.13 gives a batch-1 map of at most 20,480 values to its slower im2col path
// (the cpu preset's first and third 3x3 layers; docs/performance.md). Elsewhere F::conv2d. The sums run in
// oneDNN's order: equal to float rounding.
torch::Tensor conv_for_inference(const torch::Tensor& x, const torch::Tensor& weight, int64_t stride,
                                 int64_t padding);

// The weight of a depthwise convolution (C, 1, k, k) rearranged as (k * k, C), each tap's C weights contiguous,
// for depthwise_conv_for_inference: rearranged again only when the weight changes (its storage or its version,
// which every in-place write such as an optimiser step or a checkpoint load advances; an inference tensor,
// which has no version, at every call). Safe to share between threads. A copy (a module's clone()) starts
// empty.
class DepthwiseTaps {
 public:
  DepthwiseTaps() = default;
  DepthwiseTaps(const DepthwiseTaps&);
  DepthwiseTaps& operator=(const DepthwiseTaps&);
  torch::Tensor of(const torch::Tensor& weight);

 private:
  std::mutex mutex_;
  torch::Tensor taps_;
  const void* source_ = nullptr;
  int64_t version_ = -1;
};

// depthwise_conv_for_inference(x, weight, taps, stride, padding) = F::conv2d(F::pad(x, padding), weight, {},
// stride, 0, 1, C): a depthwise convolution without bias, x (B, C, H, W), weight (C, 1, k, k), padding the zeros
// around x in F::pad's order (left, right, top, bottom) -> (B, C, (H + top + bottom - k) / stride + 1,
// (W + left + right - k) / stride + 1), channels-last. For maps where depthwise_conv_applies (no gradient
// recorded; x a float32 channels-last CPU map of a multiple of 16 channels; k 3 or 5, stride 1 or 2, each
// padding below k; the caller checks): one hand-vectorised pass, a block of an output row's pixels and
// channels at a time with each tap row's weights held in registers, the padding's zeros skipped instead of
// copied; each output's sum over the taps in row-major order from zero, equal to conv2d to float rounding
// (oneDNN forms the same sums). At batch 1 with a CoreTeam current on this thread (src/core/core_team.h) its
// ranks share the output rows (the same values to the bit).
bool depthwise_conv_applies(const torch::Tensor& x, const torch::Tensor& weight, int64_t stride,
                            const std::vector<int64_t>& padding);
torch::Tensor depthwise_conv_for_inference(const torch::Tensor& x, const torch::Tensor& weight, DepthwiseTaps& taps,
                                           int64_t stride, const std::vector<int64_t>& padding);

// spatial_soft_argmax_pool(map) = the small CNN's pooling (models/vint.h): per channel the mean over space and
// the expected x and y in [-1, 1] under the softmax over positions, map (B, C, H, W) -> (B, 3 C) as [means,
// expected x, expected y]. One LibTorch softmax, then one pass instead of some dozen ops; the sums in another
// order than LibTorch's reductions: equal to float rounding. `spatial_soft_argmax_pool_applies`: no gradient
// recorded, a float32 CPU map of any layout.
bool spatial_soft_argmax_pool_applies(const torch::Tensor& map);
torch::Tensor spatial_soft_argmax_pool(const torch::Tensor& map);

// The instruction sets the few-rows pass is compiled for (x86-64; elsewhere only kBaseline, the compiler's
// default vectors), whether this CPU has one, and the best it has (what linear_for_inference uses).
enum class InstructionSet { kBaseline, kAvx2, kAvx512 };
bool cpu_supports(InstructionSet set);
InstructionSet best_instruction_set();
// linear_for_inference's pass in a given instruction set (tests run each one the CPU has). Throws unless
// few_rows_linear_applies and cpu_supports(set).
torch::Tensor few_rows_linear(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias,
                              InstructionSet set);

// depthwise_conv_for_inference's pass in a given instruction set, with taps = DepthwiseTaps().of(weight)
// (tests run each one the CPU has). Throws unless depthwise_conv_applies and cpu_supports(set).
torch::Tensor depthwise_conv(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& taps,
                             int64_t stride, const std::vector<int64_t>& padding, InstructionSet set);

// affine_columns with the matrix stored as IEEE float16 (the bits, the same layout): each weight widened to
// float32 exactly, the products and sums in float32 in affine_columns' order, so the result equals
// affine_columns on the widened matrix to float rounding; half the bytes streamed. `set` as above (the CPU must
// have it; kAvx2 also needs F16C, which every AVX2 CPU of x86-64-v3 has).
void affine_columns_float16(const float* x, const uint16_t* columns, const float* bias, float* y, int64_t in,
                            int64_t out, InstructionSet set = best_instruction_set());

}  // namespace dnd::models
