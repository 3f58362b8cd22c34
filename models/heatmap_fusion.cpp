#include "models/heatmap_fusion.h"

#include <torch/torch.h>

#include "src/core/check.h"

namespace dnd::models {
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

// Squared distance of every pixel centre from each centre: centres (B, 2) -> (B, S, S), in the centres'
// dtype.
torch::Tensor squared_distance(const torch::Tensor& centres, int64_t image_size) {
  const auto coords = torch::arange(image_size, centres.options());
  const auto dx = coords.view({1, 1, -1}) - centres.select(1, 0).view({-1, 1, 1});  // columns: x
  const auto dy = coords.view({1, -1, 1}) - centres.select(1, 1).view({-1, 1, 1});  // rows: y
  return dx * dx + dy * dy;
}

}  // namespace

torch::Tensor binary_heatmap(const torch::Tensor& centres, int64_t image_size, double radius) {
  check_centres(centres);
  const auto rounded = centres.detach().to(torch::kFloat32).round();
  return red_image((squared_distance(rounded, image_size) <= radius * radius).to(torch::kFloat32));
}

torch::Tensor soft_heatmap(const torch::Tensor& centres, int64_t image_size, double radius, double edge) {
  check_centres(centres);
  DND_CHECK(edge > 0, "soft heatmap edge must be > 0, got ", edge);
  const auto dtype =
      centres.is_floating_point() ? centres.scalar_type() : torch::kFloat32;  // float64 for gradient checks
  // The epsilon keeps the gradient of the distance finite at the centre.
  const auto distance = (squared_distance(centres.to(dtype), image_size) + 1e-6).sqrt();
  return red_image(torch::sigmoid((radius - distance) / edge));
}

torch::Tensor straight_through_heatmap(const torch::Tensor& centres, int64_t image_size, double radius,
                                       double edge) {
  const auto soft = soft_heatmap(centres, image_size, radius, edge);
  return soft + (binary_heatmap(centres, image_size, radius).to(soft.dtype()) - soft).detach();
}

}  // namespace dnd::models
