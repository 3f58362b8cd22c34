// The fused GroupNorm passes and the flattened convolution of models/fast/cpu_kernels.h.
#include "models/fast/cpu_kernels.h"
#include "models/fast/affine_columns_pass.h"

#include <ATen/Parallel.h>
#include <torch/nn/modules/normalization.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "src/core/cpu_clones.h"
#include "src/core/check.h"
#include "src/core/core_team.h"

namespace dnd::models {
namespace {


// Per-channel sums of x and x^2 over `pixels` rows of `channels` floats.
DND_CPU_CLONES void channel_sums(const float* __restrict x, int64_t pixels, int64_t channels,
                                 double* __restrict sum, double* __restrict square_sum) {
  for (int64_t p = 0; p < pixels; ++p) {
    const float* row = x + p * channels;
    for (int64_t c = 0; c < channels; ++c) {
      const double v = row[c];
      sum[c] += v;
      square_sum[c] += v * v;
    }
  }
}

// exp(t) for t in [-87.3, 88.4] (callers clamp) as 2^n * exp(r), n = floor(t / ln 2 + 1/2), |r| <= ln(2) / 2:
// Cephes' expf polynomial, relative error ~2 ulp. Inlined into the loops below, which it lets vectorise.
inline __attribute__((always_inline)) float exp_poly(float t) {
  const float v = t * 1.44269504088896341f + 0.5f;
  const int32_t truncated = static_cast<int32_t>(v);
  const int32_t n = truncated - (v < static_cast<float>(truncated) ? 1 : 0);  // floor(v)
  const float nf = static_cast<float>(n);
  const float r = t - nf * 0.693359375f + nf * 2.12194440e-4f;
  float q = 1.9875691500e-4f;
  q = q * r + 1.3981999507e-3f;
  q = q * r + 8.3334519073e-3f;
  q = q * r + 4.1665795894e-2f;
  q = q * r + 1.6666665459e-1f;
  q = q * r + 5.0000001201e-1f;
  q = q * (r * r) + r + 1.0f;
  const int32_t bits = (n + 127) * (1 << 23);
  float power;
  std::memcpy(&power, &bits, sizeof power);
  return q * power;
}

// y = x * scale + shift per channel, then Swish(y) = y / (1 + exp(-y)) where `swish`; out_sum[c] += y.
DND_CPU_CLONES void scale_shift_swish(const float* __restrict x, float* __restrict y, int64_t pixels,
                                      int64_t channels, const float* __restrict scale,
                                      const float* __restrict shift, bool swish, float* __restrict out_sum) {
  for (int64_t p = 0; p < pixels; ++p) {
    const float* in = x + p * channels;
    float* out = y + p * channels;
    if (!swish) {
      for (int64_t c = 0; c < channels; ++c) out[c] = in[c] * scale[c] + shift[c];
    } else {
      for (int64_t c = 0; c < channels; ++c) {
        const float z = in[c] * scale[c] + shift[c];
        float t = -z;
        t = t < -87.33654f ? -87.33654f : t;
        t = t > 88.37626f ? 88.37626f : t;
        out[c] = z / (1.0f + exp_poly(t));
      }
    }
    if (out_sum) {
      for (int64_t c = 0; c < channels; ++c) out_sum[c] += out[c];
    }
  }
}

// In place over n values: y = Mish(x * scale[i] + shift[i]) * mul[i] + add[i], where
// Mish(z) = z tanh(log(1 + e^z)) = z (e^2 + 2e) / (e^2 + 2e + 2) with e = exp(z) (z clamped at 20 inside the
// exponential, where the ratio is 1 in float).
DND_CPU_CLONES void affine_mish_affine(float* __restrict x, int64_t n, const float* __restrict scale,
                                       const float* __restrict shift, const float* __restrict mul,
                                       const float* __restrict add) {
  for (int64_t i = 0; i < n; ++i) {
    const float z = x[i] * scale[i] + shift[i];
    float t = z < -87.33654f ? -87.33654f : z;
    t = t > 20.0f ? 20.0f : t;
    const float e = exp_poly(t);
    const float m = e * (e + 2.0f);
    x[i] = z * m / (m + 2.0f) * mul[i] + add[i];
  }
}

// y += x0 r0 + x1 r1 + x2 r2 + x3 r3 over `out` entries (four rows of the matrix per pass over y).
DND_CPU_CLONES void add_four_rows(const float* __restrict r0, const float* __restrict r1,
                                  const float* __restrict r2, const float* __restrict r3, float x0, float x1,
                                  float x2, float x3, float* __restrict y, int64_t out) {
  for (int64_t i = 0; i < out; ++i) y[i] += x0 * r0[i] + x1 * r1[i] + x2 * r2[i] + x3 * r3[i];
}

DND_CPU_CLONES void add_row(const float* __restrict r, float x, float* __restrict y, int64_t out) {
  for (int64_t i = 0; i < out; ++i) y[i] += x * r[i];
}

}  // namespace

bool fused_group_norm_applies(const torch::Tensor& x, const torch::nn::GroupNorm& norm) {
  return !at::GradMode::is_enabled() && x.dim() == 4 && x.device().is_cpu() &&
         x.scalar_type() == torch::kFloat32 && x.is_contiguous(at::MemoryFormat::ChannelsLast) &&
         norm->options.affine() && norm->weight.device().is_cpu() && norm->weight.scalar_type() == torch::kFloat32 &&
         norm->bias.scalar_type() == torch::kFloat32;
}

torch::Tensor group_norm_swish(const torch::Tensor& x, const torch::nn::GroupNorm& norm, bool swish,
                               torch::Tensor* channel_means) {
  DND_CHECK(fused_group_norm_applies(x, norm), "group_norm_swish: needs no grad mode, a float32 channels-last CPU ",
            "map (B, C, H, W) and an affine float32 CPU GroupNorm; got ", x.sizes(), " ", x.scalar_type(), " on ",
            x.device());
  const int64_t batch = x.size(0), channels = x.size(1), pixels = x.size(2) * x.size(3);
  const int64_t groups = norm->options.num_groups();
  DND_CHECK(norm->options.num_channels() == channels && channels % groups == 0, "group_norm_swish: the map has ",
            channels, " channels, the GroupNorm ", norm->options.num_channels(), " in ", groups, " groups");
  const int64_t per_group = channels / groups;
  auto y = torch::empty_like(x, at::MemoryFormat::ChannelsLast);
  torch::Tensor means;
  if (channel_means) means = torch::zeros({batch, channels, 1, 1}, x.options());
  const auto weight = norm->weight.contiguous(), bias = norm->bias.contiguous();
  const float* gamma = weight.data_ptr<float>();
  const float* beta = bias.data_ptr<float>();
  const double eps = norm->options.eps();
  const float* in = x.data_ptr<float>();
  float* out = y.data_ptr<float>();
  float* mean_out = channel_means ? means.data_ptr<float>() : nullptr;
  // The scale and shift per channel from the per-channel sums of the whole map.
  const auto scale_and_shift = [&](const double* sum, const double* square_sum, float* scale, float* shift) {
    for (int64_t g = 0; g < groups; ++g) {
      double s = 0, s2 = 0;
      for (int64_t c = g * per_group; c < (g + 1) * per_group; ++c) {
        s += sum[c];
        s2 += square_sum[c];
      }
      const double n = static_cast<double>(per_group * pixels), mean = s / n;
      const double rstd = 1.0 / std::sqrt(std::max(s2 / n - mean * mean, 0.0) + eps);
      for (int64_t c = g * per_group; c < (g + 1) * per_group; ++c) {
        scale[c] = static_cast<float>(rstd * gamma[c]);
        shift[c] = static_cast<float>(beta[c] - mean * rstd * gamma[c]);
      }
    }
  };
  CoreTeam* team = CoreTeam::current();
  if (batch == 1 && team && team->size() > 1 && pixels >= team->size()) {
    // Batch 1 on a CoreTeam: each rank sums its rows of pixels, every rank adds the ranks' sums in rank order
    // (the same scale and shift on all), then maps its own rows.
    const int size = team->size();
    std::vector<double> sums(static_cast<size_t>(2 * size * channels), 0.0);
    std::vector<float> out_sums(static_cast<size_t>(size * channels), 0.0f);
    team->run([&](int rank) {
      const int64_t first = pixels * rank / size, count = pixels * (rank + 1) / size - first;
      double* sum = sums.data() + 2 * rank * channels;
      channel_sums(in + first * channels, count, channels, sum, sum + channels);
      team->barrier();
      std::vector<double> total(static_cast<size_t>(2 * channels), 0.0);
      for (int r = 0; r < size; ++r) {
        for (int64_t i = 0; i < 2 * channels; ++i) total[static_cast<size_t>(i)] += sums[2 * r * channels + i];
      }
      std::vector<float> scale(static_cast<size_t>(channels)), shift(static_cast<size_t>(channels));
      scale_and_shift(total.data(), total.data() + channels, scale.data(), shift.data());
      scale_shift_swish(in + first * channels, out + first * channels, count, channels, scale.data(), shift.data(),
                        swish, mean_out ? out_sums.data() + rank * channels : nullptr);
    });
    if (mean_out) {
      for (int64_t c = 0; c < channels; ++c) {
        float total = 0;
        for (int r = 0; r < size; ++r) total += out_sums[static_cast<size_t>(r * channels + c)];
        mean_out[c] = total / static_cast<float>(pixels);
      }
      *channel_means = means;
    }
    return y;
  }
  at::parallel_for(0, batch, 1, [&](int64_t begin, int64_t end) {
    std::vector<double> sum(static_cast<size_t>(channels)), square_sum(static_cast<size_t>(channels));
    std::vector<float> scale(static_cast<size_t>(channels)), shift(static_cast<size_t>(channels));
    for (int64_t b = begin; b < end; ++b) {
      std::fill(sum.begin(), sum.end(), 0.0);
      std::fill(square_sum.begin(), square_sum.end(), 0.0);
      const float* xb = in + b * pixels * channels;
      channel_sums(xb, pixels, channels, sum.data(), square_sum.data());
      scale_and_shift(sum.data(), square_sum.data(), scale.data(), shift.data());
      float* sums = mean_out ? mean_out + b * channels : nullptr;
      scale_shift_swish(xb, out + b * pixels * channels, pixels, channels, scale.data(), shift.data(), swish, sums);
      if (sums) {
        for (int64_t c = 0; c < channels; ++c) sums[c] /= static_cast<float>(pixels);
      }
    }
  });
  if (channel_means) *channel_means = means;
  return y;
}

namespace {

// The mean and 1 / std of groups [first_group, last_group) of kSamples samples (sample k at x + k * stride),
// each group summed in double in the order of its values, the samples' sums as independent chains: each
// the same to the bit as for the sample alone (kSamples = 1), in a fraction of the time of one chain after
// the other (each addition waits for the one before it in its chain).
template <int kSamples>
void group_statistics(const float* x, int64_t stride, const GroupNormRows& norm, int64_t first_group,
                      int64_t last_group, double* mean, double* rstd) {
  const int64_t group_size = norm.channels / norm.groups * norm.length;
  for (int64_t g = first_group; g < last_group; ++g) {
    const float* block = x + (g - first_group) * group_size;
    double s[kSamples] = {}, s2[kSamples] = {};
    for (int64_t i = 0; i < group_size; ++i) {
      for (int k = 0; k < kSamples; ++k) {
        const float v = block[k * stride + i];
        s[k] += v;
        s2[k] += static_cast<double>(v) * v;
      }
    }
    for (int k = 0; k < kSamples; ++k) {
      const double m = s[k] / static_cast<double>(group_size);
      mean[k * norm.groups + g] = m;
      rstd[k * norm.groups + g] =
          1.0 / std::sqrt(std::max(s2[k] / static_cast<double>(group_size) - m * m, 0.0) + norm.eps);
    }
  }
}

// The per-value affine maps around Mish spelled out from each group's statistics (mean and rstd indexed by
// group), so that the groups are one vectorised pass (a channel's row is only L <= a few values long): the
// per-channel scale and shift first (a loop the compiler vectorises, the same double arithmetic per channel),
// then each repeated over the channel's L values (at L = 1 the per-channel arrays serve as they are).
void normalise_film_mish(float* x, const GroupNormRows& norm, int64_t first_group, int64_t last_group,
                         const double* mean, const double* rstd, const float* film_row, bool film_scale,
                         float* scratch) {
  const int64_t per_group = norm.channels / norm.groups, length = norm.length;
  const int64_t first = first_group * per_group, channels = (last_group - first_group) * per_group;
  const int64_t values = channels * length;
  thread_local std::vector<float> per_channel;
  if (per_channel.size() < static_cast<size_t>(4 * channels)) per_channel.resize(static_cast<size_t>(4 * channels));
  float* channel_scale = per_channel.data();
  float* channel_shift = channel_scale + channels;
  float* ones = channel_shift + channels;
  float* zeros = ones + channels;
  for (int64_t g = first_group; g < last_group; ++g) {
    const double m = mean[g], r = rstd[g];
    const int64_t c0 = g * per_group - first;
    const float* gamma = norm.gamma + g * per_group;
    const float* beta = norm.beta + g * per_group;
    for (int64_t c = 0; c < per_group; ++c) {
      const double s = r * gamma[c];
      channel_scale[c0 + c] = static_cast<float>(s);
      channel_shift[c0 + c] = static_cast<float>(beta[c] - m * s);
    }
  }
  // FiLM: y * scale + bias (scale in the first C offsets, bias in the next C) or y + bias.
  const float* film_mul = ones;
  const float* film_add = zeros;
  if (film_row) {
    film_add = film_row + first + (film_scale ? norm.channels : 0);
    if (film_scale) film_mul = film_row + first;
  }
  if (!film_row || !film_scale) std::fill_n(ones, channels, 1.0f);
  if (!film_row) std::fill_n(zeros, channels, 0.0f);
  if (length == 1) {
    affine_mish_affine(x, values, channel_scale, channel_shift, film_mul, film_add);
    return;
  }
  float* scale = scratch;
  float* shift = scratch + values;
  float* mul = scratch + 2 * values;
  float* add = scratch + 3 * values;
  for (int64_t c = 0; c < channels; ++c) {
    const int64_t at = c * length;
    for (int64_t l = 0; l < length; ++l) {
      scale[at + l] = channel_scale[c];
      shift[at + l] = channel_shift[c];
      mul[at + l] = film_mul[c];
      add[at + l] = film_add[c];
    }
  }
  affine_mish_affine(x, values, scale, shift, mul, add);
}

}  // namespace

void group_norm_mish_(torch::Tensor& x, const GroupNormParameters& norm, const FilmOffsets& film) {
  DND_CHECK(x.dim() == 3 && x.device().is_cpu() && x.scalar_type() == torch::kFloat32 && x.is_contiguous(),
            "group_norm_mish_: needs a contiguous float32 CPU tensor (B, C, L), got ", x.sizes(), " ",
            x.scalar_type(), " on ", x.device());
  const int64_t batch = x.size(0), channels = x.size(1), length = x.size(2);
  DND_CHECK(norm.groups > 0 && channels % norm.groups == 0 && norm.weight.numel() == channels &&
                norm.bias.numel() == channels,
            "group_norm_mish_: ", channels, " channels, ", norm.groups, " groups and ", norm.weight.numel(),
            " weights do not fit");
  const int64_t values = channels * length;
  const GroupNormRows rows{channels, length, norm.groups, norm.eps, norm.weight.data_ptr<float>(),
                           norm.bias.data_ptr<float>()};
  float* data = x.data_ptr<float>();
  constexpr int kChains = 4;  // samples whose statistics are summed side by side
  at::parallel_for(0, batch, std::max<int64_t>(kChains, 32768 / std::max<int64_t>(values, 1)), [&](int64_t begin,
                                                                                                   int64_t end) {
    std::vector<float> scratch(static_cast<size_t>(4 * values));
    std::vector<double> mean(static_cast<size_t>(kChains * norm.groups)), rstd(mean.size());
    for (int64_t b = begin; b < end;) {
      const int count = end - b >= kChains ? kChains : 1;
      if (count == kChains) {
        group_statistics<kChains>(data + b * values, values, rows, 0, norm.groups, mean.data(), rstd.data());
      } else {
        group_statistics<1>(data + b * values, values, rows, 0, norm.groups, mean.data(), rstd.data());
      }
      for (int k = 0; k < count; ++k, ++b) {
        const float* film_row = film.offsets ? film.offsets + b * film.batch_stride : nullptr;
        normalise_film_mish(data + b * values, rows, 0, norm.groups, mean.data() + k * norm.groups,
                            rstd.data() + k * norm.groups, film_row, film.with_scale, scratch.data());
      }
    }
  });
}

void group_norm_mish_groups(float* x, const GroupNormRows& norm, int64_t first_group, int64_t last_group,
                            const float* film_row, bool film_scale, float* scratch) {
  constexpr int64_t kStackGroups = 64;  // no allocation at batch 1 for up to this many groups
  double stack[2 * kStackGroups];
  std::vector<double> heap(norm.groups > kStackGroups ? static_cast<size_t>(2 * norm.groups) : 0);
  double* mean = heap.empty() ? stack : heap.data();
  double* rstd = mean + norm.groups;
  group_statistics<1>(x, 0, norm, first_group, last_group, mean, rstd);
  normalise_film_mish(x, norm, first_group, last_group, mean, rstd, film_row, film_scale, scratch);
}

void affine_columns(const float* x, const float* columns, const float* bias, float* y, int64_t in, int64_t out) {
  affine_columns_pass(
      x, columns, bias, y, in, out,
      [&](const float* r0, const float* r1, const float* r2, const float* r3, float x0, float x1, float x2,
          float x3) { add_four_rows(r0, r1, r2, r3, x0, x1, x2, x3, y, out); },
      [&](const float* r, float x0) { add_row(r, x0, y, out); });
}

}  // namespace dnd::models
