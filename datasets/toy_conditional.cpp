#include "datasets/toy_conditional.h"

#include <torch/torch.h>

#include <cmath>

namespace dnd::datasets {

double toy_mean(const ToyConfig& config, double c) {
  return config.mean_offset + config.mean_slope * c;
}

double toy_std(const ToyConfig& config) {
  return std::hypot(config.mode_offset, config.mode_std);
}

double toy_mode_fraction(const ToyConfig& config, double c, const torch::Tensor& x) {
  const auto distance = ((x - toy_mean(config, c)).abs() - config.mode_offset).abs();
  return (distance <= 2.0 * config.mode_std).to(torch::kFloat64).mean().item<double>();
}

ToyBatch draw_toy_batch(const ToyConfig& config, int64_t batch, at::Generator& generator) {
  const auto options = torch::TensorOptions().dtype(torch::kFloat32);
  const auto cond =
      config.cond_low + (config.cond_high - config.cond_low) * torch::rand({batch, 1}, generator, options);
  const auto sign = (torch::rand({batch, 1}, generator, options) < 0.5).to(torch::kFloat32) * 2.0 - 1.0;
  const auto noise = torch::randn({batch, 1}, generator, options);
  return {cond, config.mean_offset + config.mean_slope * cond + config.mode_offset * sign +
                    config.mode_std * noise};
}

}  // namespace dnd::datasets
