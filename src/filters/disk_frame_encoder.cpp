#include "src/filters/disk_frame_encoder.h"

#include <ATen/Parallel.h>
#include <torch/torch.h>

#include "datasets/disk_dataset.h"
#include "src/filters/disk_sensor.h"

namespace dnd::filters {

DiskFrameEncoder::DiskFrameEncoder(models::DiskModel model, const Config& config, bool encode_beside)
    : model_(std::move(model)), config_(config), device_(model_->parameters().front().device()) {
  if (encode_beside && config_.disk.use_prediction && at::get_num_threads() == 1)
    side_ = std::make_unique<SideThread>();
}

torch::Tensor DiskFrameEncoder::frames(const torch::Tensor& frames) {
  frames_encoded_ += frames.size(0);
  return encode_images(model_, config_, frames.to(device_));
}

torch::Tensor DiskFrameEncoder::heatmap(const torch::Tensor& prior) {
  if (table_) return table_->lookup(prior);
  heatmaps_encoded_ += prior.size(0);
  return encode_images(model_, config_, prior_heatmap(config_, prior, HeatmapKind::kBinary));
}

DiskFrameEncoder::Tokens DiskFrameEncoder::encode(const torch::Tensor& frame, const torch::Tensor& prior) {
  if (!prior.defined()) return {frames(frame), {}};
  if (table_) return {frames(frame), heatmap(prior)};
  // The heatmap depends only on the prior, known before the frame arrives, so the frame and the heatmap go
  // through the encoder together: in one call (one pass over its weights for both images), or side by side
  // on two threads.
  const int64_t batch = frame.size(0);
  auto& encoder = model_->vision_encoder;
  const auto heat =
      datasets::normalize_images(prior_heatmap(config_, prior, HeatmapKind::kBinary), config_.disk.data);
  Tokens tokens;
  if (side_) {
    side_->run_beside([&] { tokens.frame = frames(frame); },
                      [&] { tokens.heatmap = encoder->encode_images(heat); });
  } else {
    const auto images = datasets::normalize_images(frame.to(device_), config_.disk.data);
    const auto both = encoder->encode_images(torch::cat({images, heat}));
    tokens.frame = both.narrow(0, 0, batch);
    tokens.heatmap = both.narrow(0, batch, batch);
    frames_encoded_ += batch;
  }
  heatmaps_encoded_ += batch;
  return tokens;
}

SideThread& DiskFrameEncoder::pipeline() {
  if (!pipeline_) pipeline_ = std::make_unique<SideThread>();
  return *pipeline_;
}

}  // namespace dnd::filters
