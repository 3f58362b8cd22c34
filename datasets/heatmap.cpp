#include "datasets/heatmap.h"

#include <torch/torch.h>

#include "src/core/check.h"

namespace dnd::datasets {
namespace {

void check_centres(const torch::Tensor& centres) {
  DND_CHECK(centres.dim() == 2 && centres.size(1) == 2, "heatmap centres must be (B, 2) pixels, got ",
            centres.sizes());
}

// Red channel from a (B, S, S) map; green and blue are zero.
torch::Tensor red_image(const torch::Tensor& red) {
  const auto zeros = torch::zeros_like(red);
  return torch::stack({red, zeros, zeros}, 1);
}

}  // namespace

torch::Tensor binary_heatmap(const torch::Tensor& centres, int64_t image_size, double radius) {
  check_centres(centres);
  const auto opts = torch::TensorOptions().dtype(torch::kFloat32).device(centres.device());
  const auto c = centres.detach().to(torch::kFloat32).round();
  const auto coords = torch::arange(image_size, opts);
  const auto dx = coords.view({1, 1, -1}) - c.select(1, 0).view({-1, 1, 1});
  const auto dy = coords.view({1, -1, 1}) - c.select(1, 1).view({-1, 1, 1});
  return red_image((dx * dx + dy * dy <= radius * radius).to(torch::kFloat32));
}

torch::Tensor soft_heatmap(const torch::Tensor& centres, int64_t image_size, double radius, double edge) {
  check_centres(centres);
  DND_CHECK(edge > 0, "soft heatmap edge must be > 0, got ", edge);
  const auto dtype =
      centres.is_floating_point() ? centres.scalar_type() : torch::kFloat32;  // float64 for gradient checks
  const auto opts = torch::TensorOptions().dtype(dtype).device(centres.device());
  const auto c = centres.to(dtype);
  const auto coords = torch::arange(image_size, opts);
  const auto dx = coords.view({1, 1, -1}) - c.select(1, 0).view({-1, 1, 1});
  const auto dy = coords.view({1, -1, 1}) - c.select(1, 1).view({-1, 1, 1});
  const auto distance =
      (dx * dx + dy * dy + 1e-6).sqrt();  // the epsilon keeps the gradient finite at the centre
  return red_image(torch::sigmoid((radius - distance) / edge));
}

}  // namespace dnd::datasets
