// The few-rows linear pass of models/fast/cpu_kernels.h and the instruction sets it runs in.
#include "models/fast/cpu_kernels.h"
#include "models/fast/affine_columns_pass.h"
#include "models/fast/float_vectors.h"

#include <ATen/Parallel.h>
#include <ATen/core/grad_mode.h>
#include <torch/nn/functional/linear.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>

#if defined(__GNUC__) && defined(__x86_64__)
#include <immintrin.h>
#endif

#include "src/core/cpu_clones.h"
#include "src/core/check.h"
#include "src/core/core_team.h"

namespace dnd::models {
namespace {

// The sums of the lanes of a, b, c, d (4, 8 or 16 lanes) as one 4-vector: the upper halves added onto the
// lower ones down to 4 lanes, then a 4 x 4 transpose-and-add.
inline __attribute__((always_inline)) Float4 lane_sums(Float4 a, Float4 b, Float4 c, Float4 d) {
  const Float4 ab = __builtin_shufflevector(a, b, 0, 4, 2, 6) + __builtin_shufflevector(a, b, 1, 5, 3, 7);
  const Float4 cd = __builtin_shufflevector(c, d, 0, 4, 2, 6) + __builtin_shufflevector(c, d, 1, 5, 3, 7);
  return __builtin_shufflevector(ab, cd, 0, 1, 4, 5) + __builtin_shufflevector(ab, cd, 2, 3, 6, 7);
}
inline __attribute__((always_inline)) Float4 halves_added(Float8 v) {
  return __builtin_shufflevector(v, v, 0, 1, 2, 3) + __builtin_shufflevector(v, v, 4, 5, 6, 7);
}
inline __attribute__((always_inline)) Float8 halves_added(Float16 v) {
  return __builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7) +
         __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15);
}
template <typename V>
inline __attribute__((always_inline)) Float4 lane_sums(V a, V b, V c, V d) {
  return lane_sums(halves_added(a), halves_added(b), halves_added(c), halves_added(d));
}

// y (rows, out) = x (rows, in) W^T (+ bias), W (out, in) row-major: blocks of `Rows` rows and 4 outputs, each
// weight row read once per block of rows, the products accumulated in vectors of `Lanes` floats along `in`
// and summed across lanes at the end. Inlined into one function per instruction set (few_rows_pass
// below), whose registers hold the Rows x 4 accumulators.
// Outputs [0, out) of each row, written at y[r * y_stride + o] (a CoreTeam's rank writes its columns of a
// wider output).
template <int Lanes, int Rows>
inline __attribute__((always_inline)) void few_rows_block(const float* __restrict x, const float* __restrict w,
                                                          const float* __restrict bias, float* __restrict y,
                                                          int64_t in, int64_t out, int64_t y_stride) {
  using V = FloatVector<Lanes>;
  const int64_t vector_in = in - in % Lanes;
  int64_t o = 0;
  for (; o + 4 <= out; o += 4) {
    V acc[Rows][4] = {};
    const float* w0 = w + o * in;
    for (int64_t i = 0; i < vector_in; i += Lanes) {
      V wv[4];
      for (int k = 0; k < 4; ++k) std::memcpy(&wv[k], w0 + k * in + i, sizeof(V));
      for (int r = 0; r < Rows; ++r) {
        V xv;
        std::memcpy(&xv, x + r * in + i, sizeof(V));
        for (int k = 0; k < 4; ++k) acc[r][k] += xv * wv[k];
      }
    }
    for (int r = 0; r < Rows; ++r) {
      const Float4 sums = lane_sums(acc[r][0], acc[r][1], acc[r][2], acc[r][3]);
      for (int k = 0; k < 4; ++k) {
        float sum = sums[k];
        for (int64_t i = vector_in; i < in; ++i) sum += x[r * in + i] * w0[k * in + i];
        y[r * y_stride + o + k] = sum + (bias ? bias[o + k] : 0.0f);
      }
    }
  }
  for (; o < out; ++o) {  // the last out % 4 outputs
    for (int r = 0; r < Rows; ++r) {
      float sum = bias ? bias[o] : 0.0f;
      for (int64_t i = 0; i < in; ++i) sum += x[r * in + i] * w[o * in + i];
      y[r * y_stride + o] = sum;
    }
  }
}

// Rows in blocks of up to MaxRows (the accumulators of a block fit the instruction set's registers).
template <int Lanes, int MaxRows>
inline __attribute__((always_inline)) void few_rows_blocks(const float* x, int64_t rows, const float* w,
                                                           const float* bias, float* y, int64_t in, int64_t out,
                                                           int64_t y_stride) {
  for (int64_t first = 0; first < rows; first += MaxRows) {
    const float* xb = x + first * in;
    float* yb = y + first * y_stride;
    switch (std::min<int64_t>(MaxRows, rows - first)) {
      case 1: few_rows_block<Lanes, 1>(xb, w, bias, yb, in, out, y_stride); break;
      case 2: few_rows_block<Lanes, 2>(xb, w, bias, yb, in, out, y_stride); break;
      case 3: few_rows_block<Lanes, 3>(xb, w, bias, yb, in, out, y_stride); break;
      case 4: if constexpr (MaxRows >= 4) few_rows_block<Lanes, 4>(xb, w, bias, yb, in, out, y_stride); break;
      case 5: if constexpr (MaxRows >= 5) few_rows_block<Lanes, 5>(xb, w, bias, yb, in, out, y_stride); break;
      default: if constexpr (MaxRows >= 6) few_rows_block<Lanes, 6>(xb, w, bias, yb, in, out, y_stride); break;
    }
  }
}

#if defined(__GNUC__) && defined(__x86_64__)
__attribute__((target("arch=x86-64-v4"))) void few_rows_linear_avx512(const float* x, int64_t rows, const float* w,
                                                                     const float* bias, float* y, int64_t in,
                                                                     int64_t out, int64_t y_stride) {
  few_rows_blocks<16, 6>(x, rows, w, bias, y, in, out, y_stride);  // 24 accumulators of the 32 registers
}
__attribute__((target("arch=x86-64-v3"))) void few_rows_linear_avx2(const float* x, int64_t rows, const float* w,
                                                                   const float* bias, float* y, int64_t in,
                                                                   int64_t out, int64_t y_stride) {
  few_rows_blocks<8, 3>(x, rows, w, bias, y, in, out, y_stride);  // 12 accumulators of the 16 registers
}
#endif

void few_rows_pass(const float* x, int64_t rows, const float* w, const float* bias, float* y, int64_t in,
                   int64_t out, int64_t y_stride, InstructionSet set) {
#if defined(__GNUC__) && defined(__x86_64__)
  if (set == InstructionSet::kAvx512) return few_rows_linear_avx512(x, rows, w, bias, y, in, out, y_stride);
  if (set == InstructionSet::kAvx2) return few_rows_linear_avx2(x, rows, w, bias, y, in, out, y_stride);
#endif
  few_rows_blocks<4, 3>(x, rows, w, bias, y, in, out, y_stride);
}

// IEEE binary16 -> binary32, exactly (every half value is a float).
float widen_float16(uint16_t h) {
  const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
  const uint32_t exponent = (h >> 10) & 0x1fu;
  uint32_t mantissa = h & 0x3ffu, bits = sign;
  if (exponent == 0x1fu) {
    bits |= 0x7f800000u | (mantissa << 13);  // infinity, NaN
  } else if (exponent != 0) {
    bits |= ((exponent + 112) << 23) | (mantissa << 13);  // rebias 15 -> 127
  } else if (mantissa != 0) {  // subnormal: mantissa * 2^-24, normalised
    uint32_t shifts = 0;
    while ((mantissa & 0x400u) == 0) {
      mantissa <<= 1;
      ++shifts;
    }
    bits |= ((113 - shifts) << 23) | ((mantissa & 0x3ffu) << 13);
  }
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}

// y[i] += x0 r0[i] + x1 r1[i] + x2 r2[i] + x3 r3[i] for i in [first, out), the rows widened from float16,
// the sum formed as affine_columns forms it (the first product, then three multiply-adds, then added to y).
void add_four_rows_float16_scalar(const uint16_t* r0, const uint16_t* r1, const uint16_t* r2, const uint16_t* r3,
                                  float x0, float x1, float x2, float x3, float* y, int64_t first, int64_t out) {
  for (int64_t i = first; i < out; ++i) {
    y[i] += x0 * widen_float16(r0[i]) + x1 * widen_float16(r1[i]) + x2 * widen_float16(r2[i]) +
            x3 * widen_float16(r3[i]);
  }
}

#if defined(__GNUC__) && defined(__x86_64__)
// 16 float16 values widened (the masked form: GCC 12's unmasked one warns of its undefined pass-through).
__attribute__((target("arch=x86-64-v4"), always_inline)) inline __m512 widen16(const uint16_t* p) {
  return _mm512_maskz_cvtph_ps(0xffff, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)));
}
__attribute__((target("arch=x86-64-v4"))) void add_four_rows_float16_avx512(
    const uint16_t* r0, const uint16_t* r1, const uint16_t* r2, const uint16_t* r3, float x0, float x1, float x2,
    float x3, float* y, int64_t out) {
  const __m512 a0 = _mm512_set1_ps(x0), a1 = _mm512_set1_ps(x1), a2 = _mm512_set1_ps(x2), a3 = _mm512_set1_ps(x3);
  int64_t i = 0;
  for (; i + 16 <= out; i += 16) {
    __m512 t = _mm512_mul_ps(a0, widen16(r0 + i));
    t = _mm512_fmadd_ps(a1, widen16(r1 + i), t);
    t = _mm512_fmadd_ps(a2, widen16(r2 + i), t);
    t = _mm512_fmadd_ps(a3, widen16(r3 + i), t);
    _mm512_storeu_ps(y + i, _mm512_add_ps(_mm512_loadu_ps(y + i), t));
  }
  add_four_rows_float16_scalar(r0, r1, r2, r3, x0, x1, x2, x3, y, i, out);
}
__attribute__((target("arch=x86-64-v3"))) void add_four_rows_float16_avx2(
    const uint16_t* r0, const uint16_t* r1, const uint16_t* r2, const uint16_t* r3, float x0, float x1, float x2,
    float x3, float* y, int64_t out) {
  const __m256 a0 = _mm256_set1_ps(x0), a1 = _mm256_set1_ps(x1), a2 = _mm256_set1_ps(x2), a3 = _mm256_set1_ps(x3);
  int64_t i = 0;
  for (; i + 8 <= out; i += 8) {
    __m256 t = _mm256_mul_ps(a0, _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(r0 + i))));
    t = _mm256_fmadd_ps(a1, _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(r1 + i))), t);
    t = _mm256_fmadd_ps(a2, _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(r2 + i))), t);
    t = _mm256_fmadd_ps(a3, _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(r3 + i))), t);
    _mm256_storeu_ps(y + i, _mm256_add_ps(_mm256_loadu_ps(y + i), t));
  }
  add_four_rows_float16_scalar(r0, r1, r2, r3, x0, x1, x2, x3, y, i, out);
}
#endif

// Products of at least this many multiply-adds are shared over a current CoreTeam (smaller ones cost less
// than the team's fork and barrier): the transformers' projections, not the encoder's squeeze-and-excitation.
constexpr int64_t kMinTeamMultiplyAdds = int64_t{1} << 17;

// The pass on tensors for which few_rows_linear_applies, into a new (..., out). Where a CoreTeam is current
// and the product is large enough, each rank computes a contiguous range of the outputs (whole 16-float
// lines of each row, so that the ranks write no line in common), each value as one thread computes it.
torch::Tensor few_rows_output(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias,
                              InstructionSet set) {
  auto sizes = x.sizes().vec();
  const int64_t in = weight.size(1), out = weight.size(0), rows = x.numel() / in;
  sizes.back() = out;
  auto y = torch::empty(sizes, x.options());
  const float* xs = x.data_ptr<float>();
  const float* w = weight.data_ptr<float>();
  const float* b = bias.defined() ? bias.data_ptr<float>() : nullptr;
  float* ys = y.data_ptr<float>();
  CoreTeam* team = CoreTeam::current();
  if (team == nullptr || team->size() < 2 || rows * in * out < kMinTeamMultiplyAdds) {
    few_rows_pass(xs, rows, w, b, ys, in, out, out, set);
    return y;
  }
  const int64_t lines = (out + 15) / 16, size = team->size();
  team->run([&](int rank) {
    const int64_t first = std::min(out, lines * rank / size * 16);
    const int64_t last = std::min(out, lines * (rank + 1) / size * 16);
    if (last > first) {
      few_rows_pass(xs, rows, w + first * in, b ? b + first : nullptr, ys + first, in, last - first, out, set);
    }
  });
  return y;
}

}  // namespace

bool few_rows_linear_applies(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias) {
  const auto cpu_float = [](const torch::Tensor& t) {
    return t.device().is_cpu() && t.scalar_type() == torch::kFloat32 && t.is_contiguous();
  };
  return !at::GradMode::is_enabled() && x.dim() >= 1 && cpu_float(x) && weight.dim() == 2 && cpu_float(weight) &&
         weight.size(1) > 0 && x.size(-1) == weight.size(1) && x.numel() / weight.size(1) <= kFewRows &&
         (!bias.defined() || (cpu_float(bias) && bias.dim() == 1 && bias.size(0) == weight.size(0)));
}

bool cpu_supports(InstructionSet set) {
#if defined(__GNUC__) && defined(__x86_64__)
  switch (set) {
    case InstructionSet::kAvx512:
      return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
             __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512dq");
    case InstructionSet::kAvx2:
      return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && __builtin_cpu_supports("f16c");
    case InstructionSet::kBaseline:
      return true;
  }
  return false;
#else
  return set == InstructionSet::kBaseline;
#endif
}

InstructionSet best_instruction_set() {
  static const InstructionSet best = cpu_supports(InstructionSet::kAvx512) ? InstructionSet::kAvx512
                                     : cpu_supports(InstructionSet::kAvx2) ? InstructionSet::kAvx2
                                                                           : InstructionSet::kBaseline;
  return best;
}

torch::Tensor few_rows_linear(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias,
                              InstructionSet set) {
  DND_CHECK(few_rows_linear_applies(x, weight, bias), "few_rows_linear: needs no grad mode, float32 contiguous CPU ",
            "tensors, x (..., in) of at most ", kFewRows, " rows and weight (out, in); got x ", x.sizes(), " ",
            x.scalar_type(), ", weight ", weight.sizes());
  DND_CHECK(cpu_supports(set), "few_rows_linear: this CPU lacks the instruction set asked for");
  return few_rows_output(x, weight, bias, set);
}

void affine_columns_float16(const float* x, const uint16_t* columns, const float* bias, float* y, int64_t in,
                            int64_t out, InstructionSet set) {
  DND_CHECK(cpu_supports(set), "affine_columns_float16: this CPU lacks the instruction set asked for");
  using Half = uint16_t;
  const auto add_four = [&](const Half* r0, const Half* r1, const Half* r2, const Half* r3, float x0, float x1,
                            float x2, float x3) {
#if defined(__GNUC__) && defined(__x86_64__)
    if (set == InstructionSet::kAvx512) return add_four_rows_float16_avx512(r0, r1, r2, r3, x0, x1, x2, x3, y, out);
    if (set == InstructionSet::kAvx2) return add_four_rows_float16_avx2(r0, r1, r2, r3, x0, x1, x2, x3, y, out);
#endif
    add_four_rows_float16_scalar(r0, r1, r2, r3, x0, x1, x2, x3, y, 0, out);
  };
  const auto add_one = [&](const Half* r, float x0) {
    for (int64_t i = 0; i < out; ++i) y[i] += x0 * widen_float16(r[i]);
  };
  affine_columns_pass(x, columns, bias, y, in, out, add_four, add_one);
}

torch::Tensor linear_for_inference(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias) {
  if (!few_rows_linear_applies(x, weight, bias)) return torch::nn::functional::linear(x, weight, bias);
  return few_rows_output(x, weight, bias, best_instruction_set());
}

}  // namespace dnd::models
