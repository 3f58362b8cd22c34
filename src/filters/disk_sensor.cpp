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

torch::Tensor context_features(models::DiskModel& model, const Config& config, const torch::Tensor& frames) {
  const auto tokens = encode_images(model, config, frames);
  const auto index = context_index_table(config.disk.data, frames.size(0)).to(tokens.device());
  const auto context = tokens.index_select(0, index.flatten()).view({index.size(0), index.size(1), -1});
  return model->vision_encoder->aggregate(context);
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

void check_disk_initial_state(const std::string& who, const torch::Tensor& initial_state) {
  DND_CHECK(initial_state.dim() == 2 && initial_state.size(1) == 4, who,
            "::reset: initial state must be (B, 4) = [x, y, vx, vy], got ", initial_state.sizes());
}

void check_disk_frame(const std::string& who, const torch::Tensor& frame, int64_t batch) {
  DND_CHECK(frame.dim() == 4 && frame.size(0) == batch && frame.size(1) == 3, who, "::step: frame must be (", batch,
            ", 3, S, S), got ", frame.sizes());
}

DiskFeatureFilter::DiskFeatureFilter(models::DiskModel model, Config config)
    : model_(std::move(model)), config_(std::move(config)), window_(config_.disk.data) {}

int64_t DiskFeatureFilter::first_time() const { return datasets::first_sample_time(config_.disk.data); }

void DiskFeatureFilter::reset(const torch::Tensor& initial_state) {
  check_disk_initial_state(name(), initial_state);
  model_->eval();
  initial_ = initial_state.to(model_->parameters().front().device(), torch::kFloat32);
  window_.clear();
  time_ = 0;
  start(initial_);
}

Belief DiskFeatureFilter::step(const torch::Tensor& frame) {
  DND_CHECK(initial_.defined(), name(), "::step before reset");
  check_disk_frame(name(), frame, initial_.size(0));
  torch::NoGradGuard no_grad;
  const int64_t t = time_++;
  window_.push(encode_images(model_, config_, frame.to(initial_.device())));
  if (t < first_time()) return {initial_.slice(1, 0, state_columns()).clone()};
  return update(model_->vision_encoder->aggregate(window_.context()));
}

torch::Tensor DiskFeatureFilter::rollout(const DiskWindows& windows, at::Generator& /*generator*/) {
  const int64_t first = first_time();
  const auto features = context_features(model_, config_, windows.frames);  // (T - t0, E)
  start(windows.initial);
  std::vector<torch::Tensor> estimates;
  for (int64_t j = 0; j < windows.length; ++j) {
    estimates.push_back(update(features.index_select(0, windows.starts + (j - first))).mean.slice(1, 0, 2));
  }
  return torch::stack(estimates, 0);
}

}  // namespace dnd::filters
