// The convolutions of models/fast/cpu_kernels.h for inference: pointwise_conv_for_inference (EfficientNet-B0's
// 1x1 convolutions as oneDNN's sgemm, at batch 1 shared over a CoreTeam) and conv_for_inference (oneDNN in
// channels-last).
#include "models/fast/cpu_kernels.h"

#include <ATen/Config.h>
#include <ATen/Context.h>
#include <ATen/core/grad_mode.h>
#include <ATen/ops/conv2d.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/mkldnn_convolution.h>
#include <ATen/ops/mm.h>

#include <cstdint>

#if DND_HAVE_DNNL
#include <oneapi/dnnl/dnnl.h>
#endif

#include "src/core/check.h"
#include "src/core/core_team.h"

namespace dnd::models {
namespace {

// Below this many pixels the ranks share the output channels (each reads half the weight) instead of the
// pixels (each would read all of it for a few rows): measured on EfficientNet-B0's maps at 128 px, the
// channels are faster at 4 x 4 pixels and the rows from 8 x 8 up.
constexpr int64_t kMinPixelsForRowSplit = 64;

// A float32 channels-last CPU map and a contiguous 1x1 weight (C_out, C_in, 1, 1), no gradient to record.
bool pointwise_applies(const torch::Tensor& x, const torch::Tensor& weight) {
  return !at::GradMode::is_enabled() && x.dim() == 4 && x.device().is_cpu() && x.scalar_type() == torch::kFloat32 &&
         x.is_contiguous(at::MemoryFormat::ChannelsLast) && weight.dim() == 4 && weight.size(1) == x.size(1) &&
         weight.size(2) == 1 && weight.size(3) == 1 && weight.device().is_cpu() &&
         weight.scalar_type() == torch::kFloat32 && weight.is_contiguous();
}

// out[r, c] = sum_k in[r, k] matrix[c, k] for the rows [first_row, first_row + rows) and the output columns
// [first_column, first_column + columns) of row-major in (R, K), matrix (C, K) and out (R, C). Through
// oneDNN's sgemm where the build has its header (its AVX-512 kernels run about twice OpenBLAS's at
// EfficientNet-B0's shapes on this machine; docs/performance.md), else LibTorch's mm (OpenBLAS).
void multiply_rows(const torch::Tensor& in, const torch::Tensor& matrix, const torch::Tensor& out, int64_t first_row,
                   int64_t rows, int64_t first_column, int64_t columns) {
#if DND_HAVE_DNNL
  const int64_t k = in.size(1), ldc = out.stride(0);
  const dnnl_status_t status =
      dnnl_sgemm('N', 'T', rows, columns, k, 1.0f, in.data_ptr<float>() + first_row * k, k,
                 matrix.data_ptr<float>() + first_column * k, k, 0.0f,
                 out.data_ptr<float>() + first_row * ldc + first_column, ldc);
  DND_CHECK(status == dnnl_success, "oneDNN's sgemm failed (status ", static_cast<int>(status), ") on a [", rows, ", ", k,
                                      "] x [", k, ", ", columns, "] product");
#else
  auto part = out.narrow(0, first_row, rows).narrow(1, first_column, columns);
  at::mm_out(part, in.narrow(0, first_row, rows), matrix.narrow(0, first_column, columns).t());
#endif
}

}  // namespace

torch::Tensor pointwise_conv_for_inference(const torch::Tensor& x, const torch::Tensor& weight) {
  if (!pointwise_applies(x, weight)) return at::conv2d(x, weight);
  CoreTeam* team = CoreTeam::current();
  if (team != nullptr && (team->size() < 2 || x.size(0) != 1)) team = nullptr;
  const int64_t in = x.size(1), out = weight.size(0), height = x.size(2), width = x.size(3);
  const int64_t pixels = x.size(0) * height * width;
  auto y = at::empty({x.size(0), out, height, width}, x.options().memory_format(at::MemoryFormat::ChannelsLast));
  // Channels-last maps are row-major [pixels, channels] matrices; the weight (out, in) is the product's
  // right-hand side transposed.
  const auto rows_in = x.permute({0, 2, 3, 1}).reshape({pixels, in});
  const auto rows_out = y.permute({0, 2, 3, 1}).view({pixels, out});
  const auto matrix = weight.view({out, in});
  if (team == nullptr) {
    multiply_rows(rows_in, matrix, rows_out, 0, pixels, 0, out);
    return y;
  }
  const int size = team->size();
  const bool by_rows = pixels >= kMinPixelsForRowSplit;
  team->run([&](int rank) {
    const int64_t units = by_rows ? pixels : out;
    const int64_t first = units * rank / size, count = units * (rank + 1) / size - first;
    if (count == 0) return;
    if (by_rows) {
      multiply_rows(rows_in, matrix, rows_out, first, count, 0, out);
    } else {
      multiply_rows(rows_in, matrix, rows_out, 0, pixels, first, count);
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
