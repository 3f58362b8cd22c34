#include "src/filters/disk_sensor.h"

#include <torch/torch.h>

#include <vector>

#include "datasets/disk_dataset.h"
#include "models/heatmap_fusion.h"
#include "src/core/check.h"

namespace dnd::filters {

HeatmapKind stage3_heatmap_kind(const Config& config) {
  return config.disk.stage3_heatmap == "soft" ? HeatmapKind::kSoft : HeatmapKind::kStraightThrough;
}

torch::Tensor prior_heatmap(const Config& config, const torch::Tensor& prior, HeatmapKind kind) {
  const auto& data = config.disk.data;
  const int64_t size = config.disk.generator.image_size;
  switch (kind) {
    case HeatmapKind::kSoft:
      return models::soft_heatmap(prior, size, data.heatmap_radius, data.soft_heatmap_edge);
    case HeatmapKind::kStraightThrough:
      return models::straight_through_heatmap(prior, size, data.heatmap_radius, data.soft_heatmap_edge);
    case HeatmapKind::kBinary:
      break;
  }
  return models::binary_heatmap(prior, size, data.heatmap_radius);
}

torch::Tensor encode_images(models::DiskModel& model, const Config& config, const torch::Tensor& images) {
  return model->vision_encoder->encode_images(datasets::normalize_images(images, config.disk.data));
}

torch::Tensor context_index_table(const DiskDataConfig& data, int64_t length) {
  const int64_t first = datasets::first_sample_time(data);
  std::vector<int64_t> rows;
  for (int64_t t = first; t < length; ++t) {
    for (const int64_t i : datasets::context_indices(data, t)) rows.push_back(i);
  }
  return torch::tensor(rows, torch::kInt64).view({length - first, data.context_frames + 1});
}

void FrameTokenWindow::push(torch::Tensor tokens) {
  tokens_.push_back(std::move(tokens));
  ++newest_;
  const size_t window = static_cast<size_t>(datasets::first_sample_time(data_) + 1);
  while (tokens_.size() > window) tokens_.pop_front();
}

torch::Tensor FrameTokenWindow::context() const {
  DND_CHECK(newest_ >= datasets::first_sample_time(data_), "FrameTokenWindow: frame ", newest_,
            " has no full context before t0 = ", datasets::first_sample_time(data_));
  const int64_t oldest = newest_ - static_cast<int64_t>(tokens_.size()) + 1;
  std::vector<torch::Tensor> picked;
  for (const int64_t i : datasets::context_indices(data_, newest_)) {
    picked.push_back(tokens_[static_cast<size_t>(i - oldest)]);
  }
  return torch::stack(picked, 1);
}

}  // namespace dnd::filters
