// spatial_soft_argmax_pool of models/fast/cpu_kernels.h: the small CNN's pooling as one pass after the softmax.
#include "models/fast/cpu_kernels.h"

#include <ATen/core/grad_mode.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/softmax.h>

#include <algorithm>
#include <cstdint>
#include <vector>

#include "src/core/check.h"

namespace dnd::models {
namespace {

// torch::linspace(-1, 1, n)'s values: from the start in the first half, from the end in the second.
std::vector<float> unit_linspace(int64_t n) {
  std::vector<float> values(static_cast<size_t>(n), -1.0f);
  if (n < 2) return values;
  const float step = 2.0f / static_cast<float>(n - 1);
  for (int64_t i = 0; i < n; ++i) {
    values[static_cast<size_t>(i)] = i < n / 2 ? -1.0f + step * static_cast<float>(i)
                                               : 1.0f - step * static_cast<float>(n - 1 - i);
  }
  return values;
}

}  // namespace

bool spatial_soft_argmax_pool_applies(const torch::Tensor& map) {
  return !at::GradMode::is_enabled() && map.dim() == 4 && map.device().is_cpu() &&
         map.scalar_type() == torch::kFloat32 && map.size(2) > 0 && map.size(3) > 0;
}

torch::Tensor spatial_soft_argmax_pool(const torch::Tensor& map) {
  DND_CHECK(spatial_soft_argmax_pool_applies(map), "spatial_soft_argmax_pool: needs no grad mode and a float32 ",
            "CPU map (B, C, H, W) with H, W > 0; got ", map.sizes(), " ", map.scalar_type(), " on ", map.device());
  const int64_t batch = map.size(0), channels = map.size(1), rows = map.size(2), cols = map.size(3);
  const int64_t pixels = rows * cols;
  const auto values = map.contiguous(at::MemoryFormat::ChannelsLast);  // per sample [pixels, channels]
  const auto weights = at::softmax(map.flatten(2), -1).contiguous();    // (B, C, pixels)
  auto pooled = at::empty({batch, 3 * channels}, map.options());
  const auto xs = unit_linspace(cols), ys = unit_linspace(rows);
  for (int64_t b = 0; b < batch; ++b) {
    const float* v = values.data_ptr<float>() + b * pixels * channels;
    float* mean = pooled.data_ptr<float>() + b * 3 * channels;
    float* expected_x = mean + channels;
    float* expected_y = expected_x + channels;
    std::fill(mean, mean + channels, 0.0f);
    for (int64_t p = 0; p < pixels; ++p) {
      for (int64_t c = 0; c < channels; ++c) mean[c] += v[p * channels + c];
    }
    for (int64_t c = 0; c < channels; ++c) {
      mean[c] /= static_cast<float>(pixels);
      const float* w = weights.data_ptr<float>() + (b * channels + c) * pixels;
      float sum_x = 0.0f, sum_y = 0.0f;
      for (int64_t r = 0; r < rows; ++r) {
        float row = 0.0f;
        for (int64_t q = 0; q < cols; ++q) {
          row += w[r * cols + q];
          sum_x += w[r * cols + q] * xs[static_cast<size_t>(q)];
        }
        sum_y += row * ys[static_cast<size_t>(r)];
      }
      expected_x[c] = sum_x;
      expected_y[c] = sum_y;
    }
  }
  return pooled;
}

}  // namespace dnd::models
