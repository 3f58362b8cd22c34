// The depthwise convolution of models/fast/cpu_kernels.h for inference (EfficientNet-B0's 16 depthwise layers)
// and the instruction sets it runs in.
#include "models/fast/cpu_kernels.h"
#include "models/fast/float_vectors.h"

#include <ATen/Parallel.h>
#include <ATen/core/grad_mode.h>
#include <ATen/ops/empty.h>

#include <algorithm>
#include <cstdint>
#include <cstring>

#include "src/core/check.h"
#include "src/core/core_team.h"

namespace dnd::models {
namespace {

// A channels-last map (B, H, W, C) in memory, convolved to (B, out_height, out_width, C) with `top` and
// `left` zero rows and columns before it.
struct DepthwiseShape {
  int64_t height, width, channels, out_height, out_width, top, left;
};

// One block of P consecutive outputs of one output row, NB vectors of Lanes channels each: x is the sample's
// map at the block's first channel, taps the (K * K, C) weight at it, y the block's first output; the block's
// first output reads input row iy0 and column ix0 (either may be negative: the padding). For each tap row its
// K x NB weight vectors stay in registers while the input pixels the block reads stream past them once each,
// every pixel added into the outputs it reaches; out-of-map rows and columns are skipped (the padding's zeros
// add nothing). Each output's sum runs over the taps in row-major order, from zero.
template <int Lanes, int K, int S, int P, int NB>
inline __attribute__((always_inline)) void output_block(const float* __restrict x, const float* __restrict taps,
                                                        float* __restrict y, const DepthwiseShape& s,
                                                        int64_t iy0, int64_t ix0) {
  using V = FloatVector<Lanes>;
  const int64_t c = s.channels;
  V acc[P][NB] = {};
  const int64_t first_tap_row = std::max<int64_t>(0, -iy0), end_tap_row = std::min<int64_t>(K, s.height - iy0);
  for (int64_t i = first_tap_row; i < end_tap_row; ++i) {
    const float* input_row = x + (iy0 + i) * s.width * c;
    V w[K][NB];
    _Pragma("GCC unroll 16") for (int j = 0; j < K; ++j) {
      _Pragma("GCC unroll 4") for (int n = 0; n < NB; ++n) {
        std::memcpy(&w[j][n], taps + (i * K + j) * c + n * Lanes, sizeof(V));
      }
    }
    constexpr int kPixelsRead = S * (P - 1) + K;
    _Pragma("GCC unroll 64") for (int r = 0; r < kPixelsRead; ++r) {
      const int64_t ix = ix0 + r;
      if (ix < 0 || ix >= s.width) continue;
      V in[NB];
      _Pragma("GCC unroll 4") for (int n = 0; n < NB; ++n) {
        std::memcpy(&in[n], input_row + ix * c + n * Lanes, sizeof(V));
      }
      _Pragma("GCC unroll 16") for (int p = 0; p < P; ++p) {
        const int j = r - S * p;  // the tap column through which pixel r reaches output p
        if (j < 0 || j >= K) continue;
        _Pragma("GCC unroll 4") for (int n = 0; n < NB; ++n) acc[p][n] += in[n] * w[j][n];
      }
    }
  }
  for (int p = 0; p < P; ++p) {
    for (int n = 0; n < NB; ++n) std::memcpy(y + p * c + n * Lanes, &acc[p][n], sizeof(V));
  }
}

// Output rows [first_row, end_row) of the flattened (B * out_height) rows, NB * Lanes channels from channel 0
// of x, taps and y: each row's outputs in blocks of P, then 4, then 1.
template <int Lanes, int K, int S, int P, int NB>
inline __attribute__((always_inline)) void channel_group_rows(const float* x, const float* taps, float* y,
                                                              const DepthwiseShape& s, int64_t first_row,
                                                              int64_t end_row) {
  const int64_t c = s.channels;
  for (int64_t row = first_row; row < end_row; ++row) {
    const int64_t b = row / s.out_height, oy = row % s.out_height;
    const float* sample = x + b * s.height * s.width * c;
    float* out = y + row * s.out_width * c;
    const int64_t iy0 = oy * S - s.top;
    int64_t ox = 0;
    for (; ox + P <= s.out_width; ox += P) {
      output_block<Lanes, K, S, P, NB>(sample, taps, out + ox * c, s, iy0, ox * S - s.left);
    }
    if constexpr (P > 4) {
      for (; ox + 4 <= s.out_width; ox += 4) {
        output_block<Lanes, K, S, 4, NB>(sample, taps, out + ox * c, s, iy0, ox * S - s.left);
      }
    }
    for (; ox < s.out_width; ++ox) output_block<Lanes, K, S, 1, NB>(sample, taps, out + ox * c, s, iy0, ox * S - s.left);
  }
}

// The channels in groups of NB vectors (then single vectors), each group over all the rows before the next:
// a group's slice of the map and its taps stay in the first-level cache (EfficientNet-B0's 16 layers on one
// 128 px image: 183 us against 220 with the rows outermost; docs/performance.md).
template <int Lanes, int K, int S, int P, int NB>
inline __attribute__((always_inline)) void depthwise_rows_ks(const float* x, const float* taps, float* y,
                                                             const DepthwiseShape& s, int64_t first_row,
                                                             int64_t end_row) {
  int64_t ch = 0;
  for (; ch + NB * Lanes <= s.channels; ch += NB * Lanes) {
    channel_group_rows<Lanes, K, S, P, NB>(x + ch, taps + ch, y + ch, s, first_row, end_row);
  }
  for (; ch < s.channels; ch += Lanes) {
    channel_group_rows<Lanes, K, S, P, 1>(x + ch, taps + ch, y + ch, s, first_row, end_row);
  }
}

template <int Lanes, int P, int NB>
inline __attribute__((always_inline)) void depthwise_rows_in(const float* x, const float* taps, float* y,
                                                             const DepthwiseShape& s, int kernel, int stride,
                                                             int64_t first_row, int64_t end_row) {
  if (kernel == 3 && stride == 1) return depthwise_rows_ks<Lanes, 3, 1, P, NB>(x, taps, y, s, first_row, end_row);
  if (kernel == 3 && stride == 2) return depthwise_rows_ks<Lanes, 3, 2, P, NB>(x, taps, y, s, first_row, end_row);
  if (kernel == 5 && stride == 1) return depthwise_rows_ks<Lanes, 5, 1, P, NB>(x, taps, y, s, first_row, end_row);
  depthwise_rows_ks<Lanes, 5, 2, P, NB>(x, taps, y, s, first_row, end_row);
}

// Per instruction set, the block that fits its registers: AVX-512 8 outputs x 2 vectors (16 accumulators,
// 10 weights and 2 inputs of the 32 registers), AVX2 and the baseline 8 x 1 (of 16).
#if defined(__GNUC__) && defined(__x86_64__)
__attribute__((target("arch=x86-64-v4"))) void depthwise_rows_avx512(const float* x, const float* taps, float* y,
                                                                    const DepthwiseShape& s, int kernel,
                                                                    int stride, int64_t first_row,
                                                                    int64_t end_row) {
  depthwise_rows_in<16, 8, 2>(x, taps, y, s, kernel, stride, first_row, end_row);
}
__attribute__((target("arch=x86-64-v3"))) void depthwise_rows_avx2(const float* x, const float* taps, float* y,
                                                                  const DepthwiseShape& s, int kernel, int stride,
                                                                  int64_t first_row, int64_t end_row) {
  depthwise_rows_in<8, 8, 1>(x, taps, y, s, kernel, stride, first_row, end_row);
}
#endif

void depthwise_rows(const float* x, const float* taps, float* y, const DepthwiseShape& s, int kernel, int stride,
                    int64_t first_row, int64_t end_row, InstructionSet set) {
#if defined(__GNUC__) && defined(__x86_64__)
  if (set == InstructionSet::kAvx512) return depthwise_rows_avx512(x, taps, y, s, kernel, stride, first_row, end_row);
  if (set == InstructionSet::kAvx2) return depthwise_rows_avx2(x, taps, y, s, kernel, stride, first_row, end_row);
#endif
  depthwise_rows_in<4, 8, 1>(x, taps, y, s, kernel, stride, first_row, end_row);
}

int64_t output_size(int64_t size, int64_t before, int64_t after, int64_t kernel, int64_t stride) {
  return (size + before + after - kernel) / stride + 1;
}

DepthwiseShape depthwise_shape(const torch::Tensor& x, int64_t kernel, int64_t stride,
                               const std::vector<int64_t>& padding) {
  return {x.size(2),
          x.size(3),
          x.size(1),
          output_size(x.size(2), padding[2], padding[3], kernel, stride),
          output_size(x.size(3), padding[0], padding[1], kernel, stride),
          padding[2],
          padding[0]};
}

// The pass of channels-last x with taps (k * k, C) into a new channels-last output: at batch 1 with a CoreTeam
// current its ranks share the output rows, elsewhere the rows are shared over LibTorch's intra-op threads (each
// output computed as on one thread either way).
torch::Tensor forward_pass(const torch::Tensor& x, const torch::Tensor& taps, int64_t kernel, int64_t stride,
                           const std::vector<int64_t>& padding, InstructionSet set) {
  const auto s = depthwise_shape(x, kernel, stride, padding);
  auto y = at::empty({x.size(0), s.channels, s.out_height, s.out_width},
                     x.options().memory_format(at::MemoryFormat::ChannelsLast));
  const float* in = x.data_ptr<float>();
  const float* w = taps.data_ptr<float>();
  float* out = y.data_ptr<float>();
  const auto rows = [&](int64_t begin, int64_t end) {
    depthwise_rows(in, w, out, s, static_cast<int>(kernel), static_cast<int>(stride), begin, end, set);
  };
  CoreTeam* team = CoreTeam::current();
  if (team != nullptr && team->size() > 1 && x.size(0) == 1) {
    const int size = team->size();
    team->run([&](int rank) { rows(s.out_height * rank / size, s.out_height * (rank + 1) / size); });
  } else {
    at::parallel_for(0, x.size(0) * s.out_height, std::max<int64_t>(1, 32768 / (s.out_width * s.channels)), rows);
  }
  return y;
}

// (C, 1, k, k) -> (k * k, C): each tap's C weights contiguous.
torch::Tensor rearranged_taps(const torch::Tensor& weight) {
  return weight.reshape({weight.size(0), weight.size(2) * weight.size(3)}).t().contiguous();
}

}  // namespace

DepthwiseTaps::DepthwiseTaps(const DepthwiseTaps&) {}
DepthwiseTaps& DepthwiseTaps::operator=(const DepthwiseTaps&) {
  std::lock_guard<std::mutex> lock(mutex_);
  taps_ = torch::Tensor();
  source_ = nullptr;
  version_ = -1;
  return *this;
}

torch::Tensor DepthwiseTaps::of(const torch::Tensor& weight) {
  DND_CHECK(weight.dim() == 4 && weight.size(1) == 1 && weight.size(2) == weight.size(3),
            "DepthwiseTaps: the weight must be (C, 1, k, k), got ", weight.sizes());
  // Inference tensors have no version counter: rearranged at every call.
  if (weight.is_inference()) return rearranged_taps(weight);
  std::lock_guard<std::mutex> lock(mutex_);
  const void* source = weight.data_ptr();
  const int64_t version = weight._version();
  if (!taps_.defined() || source != source_ || version != version_) {
    taps_ = rearranged_taps(weight);
    source_ = source;
    version_ = version;
  }
  return taps_;
}

bool depthwise_conv_applies(const torch::Tensor& x, const torch::Tensor& weight, int64_t stride,
                            const std::vector<int64_t>& padding) {
  if (at::GradMode::is_enabled() || x.dim() != 4 || !x.device().is_cpu() || x.scalar_type() != torch::kFloat32 ||
      !x.is_contiguous(at::MemoryFormat::ChannelsLast) || x.size(1) % 16 != 0)
    return false;
  if (weight.dim() != 4 || weight.size(0) != x.size(1) || weight.size(1) != 1 || weight.size(2) != weight.size(3) ||
      !weight.device().is_cpu() || weight.scalar_type() != torch::kFloat32)
    return false;
  const int64_t k = weight.size(2);
  if ((k != 3 && k != 5) || (stride != 1 && stride != 2) || padding.size() != 4) return false;
  for (const int64_t p : padding) {
    if (p < 0 || p >= k) return false;
  }
  return output_size(x.size(2), padding[2], padding[3], k, stride) > 0 &&
         output_size(x.size(3), padding[0], padding[1], k, stride) > 0;
}

torch::Tensor depthwise_conv(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& taps,
                             int64_t stride, const std::vector<int64_t>& padding, InstructionSet set) {
  DND_CHECK(depthwise_conv_applies(x, weight, stride, padding),
            "depthwise_conv: needs no grad mode, a float32 channels-last CPU map of a multiple of 16 channels, a "
            "(C, 1, k, k) float32 weight with k 3 or 5, stride 1 or 2 and 4 paddings (left, right, top, bottom) "
            "below k; got x ",
            x.sizes(), ", weight ", weight.sizes(), ", stride ", stride, ", padding ", c10::IntArrayRef(padding));
  DND_CHECK(cpu_supports(set), "depthwise_conv: this CPU lacks the instruction set asked for");
  const int64_t channels = x.size(1), kernel = weight.size(2);
  DND_CHECK(taps.dim() == 2 && taps.size(0) == kernel * kernel && taps.size(1) == channels && taps.is_contiguous() &&
                taps.scalar_type() == torch::kFloat32 && taps.device().is_cpu(),
            "depthwise_conv: taps must be the weight rearranged as a contiguous float32 (", kernel * kernel, ", ",
            channels, ") CPU tensor (DepthwiseTaps), got ", taps.sizes());
  return forward_pass(x, taps, kernel, stride, padding, set);
}

torch::Tensor depthwise_conv_for_inference(const torch::Tensor& x, const torch::Tensor& weight, DepthwiseTaps& taps,
                                           int64_t stride, const std::vector<int64_t>& padding) {
  return depthwise_conv(x, weight, taps.of(weight), stride, padding, best_instruction_set());
}

}  // namespace dnd::models
