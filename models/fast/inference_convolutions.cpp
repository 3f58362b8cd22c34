// The convolutions of models/fast/cpu_kernels.h for inference: pointwise_conv_for_inference (EfficientNet-B0's
// 1x1 convolutions at batch 1 shared over a CoreTeam) and conv_for_inference (oneDNN in channels-last).
#include "models/fast/cpu_kernels.h"

#include <ATen/Config.h>
#include <ATen/Context.h>
#include <ATen/core/grad_mode.h>
#include <ATen/ops/conv2d.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/mkldnn_convolution.h>
#include <ATen/ops/mm.h>

#include <cstdint>

#include "src/core/check.h"
#include "src/core/core_team.h"

namespace dnd::models {
namespace {

// Below this many pixels the ranks share the output channels (each reads half the weight) instead of the
// pixels (each would read all of it for a few rows): measured on EfficientNet-B0's maps at 128 px, the
// channels are faster at 4 x 4 pixels and the rows from 8 x 8 up.
constexpr int64_t kMinPixelsForRowSplit = 64;

// A current team, and a float32 channels-last CPU map of batch 1 and a weight (C_out, C_in / groups, k, k)
// without a gradient to record.
bool team_applies(const torch::Tensor& x, const torch::Tensor& weight, int64_t groups) {
  return CoreTeam::current() != nullptr && CoreTeam::current()->size() > 1 && !at::GradMode::is_enabled() &&
         x.dim() == 4 && x.size(0) == 1 && x.device().is_cpu() && x.scalar_type() == torch::kFloat32 &&
         x.is_contiguous(at::MemoryFormat::ChannelsLast) && weight.dim() == 4 && weight.size(1) * groups == x.size(1) &&
         weight.device().is_cpu() && weight.scalar_type() == torch::kFloat32 && weight.is_contiguous();
}

}  // namespace

torch::Tensor pointwise_conv_for_inference(const torch::Tensor& x, const torch::Tensor& weight) {
  if (!team_applies(x, weight, 1) || weight.size(2) != 1 || weight.size(3) != 1) return at::conv2d(x, weight);
  auto& team = *CoreTeam::current();
  const int64_t in = x.size(1), out = weight.size(0), height = x.size(2), width = x.size(3);
  const int64_t pixels = height * width;
  auto y = at::empty({1, out, height, width}, x.options().memory_format(at::MemoryFormat::ChannelsLast));
  // Channels-last maps of batch 1 are row-major [pixels, channels] matrices.
  const auto rows_in = x.permute({0, 2, 3, 1}).reshape({pixels, in});
  const auto rows_out = y.permute({0, 2, 3, 1}).view({pixels, out});
  const auto matrix = weight.view({out, in}).t();  // (in, out)
  const int size = team.size();
  const bool by_rows = pixels >= kMinPixelsForRowSplit;
  team.run([&](int rank) {
    const int64_t units = by_rows ? pixels : out;
    const int64_t first = units * rank / size, count = units * (rank + 1) / size - first;
    if (count == 0) return;
    if (by_rows) {
      auto part = rows_out.narrow(0, first, count);
      at::mm_out(part, rows_in.narrow(0, first, count), matrix);
    } else {
      auto part = rows_out.narrow(1, first, count);
      at::mm_out(part, rows_in, matrix.narrow(1, first, count));
    }
  });
  return y;
}

torch::Tensor conv_for_inference(const torch::Tensor& x, const torch::Tensor& weight, int64_t stride,
                                 int64_t padding) {
#if AT_MKLDNN_ENABLED()
  const bool applies = !at::GradMode::is_enabled() && at::globalContext().userEnabledMkldnn() && x.dim() == 4 &&
                       x.device().is_cpu() && x.scalar_type() == torch::kFloat32 &&
                       x.is_contiguous(at::MemoryFormat::ChannelsLast) && weight.dim() == 4 &&
                       weight.size(1) == x.size(1) && weight.device().is_cpu() &&
                       weight.scalar_type() == torch::kFloat32;
  if (applies) return at::mkldnn_convolution(x, weight, {}, {padding, padding}, {stride, stride}, {1, 1}, 1);
#endif
  return at::conv2d(x, weight, {}, stride, padding);
}

}  // namespace dnd::models
