#include "src/filters/disk_sequence_filter.h"

#include <torch/torch.h>

#include <vector>

#include "datasets/disk_dataset.h"
#include "src/core/check.h"
#include "src/filters/process_models.h"

namespace dnd::filters {

DiskSequenceRecursion::DiskSequenceRecursion(models::DiskModel model, const Config& config)
    : model_(std::move(model)), config_(config) {
  DND_CHECK(model_->lstm || model_->sequence_encoder, "DiskSequenceRecursion needs a model with an LSTM or a "
            "transformer (disk.method lstm or transformer), not one of disk.method ", config.disk.method);
}

void DiskSequenceRecursion::reset() {
  lstm_state_.reset();
  tokens_.clear();
}

torch::Tensor DiskSequenceRecursion::advance(const torch::Tensor& feature, const torch::Tensor& prior) {
  const double scale = config_.disk.data.position_scale;
  // With a sensor head the sequence model also reads the sensor's (normalised) position z_t, and corrects it.
  auto head = model_->sequence_head ? model_->sequence_head : model_->output_layer;
  const auto sensed = model_->sequence_head ? model_->output_layer->forward(feature) : torch::Tensor();
  const auto input = sensed.defined() ? torch::cat({feature, sensed, prior.to(feature.dtype()) / scale}, 1)
                                      : torch::cat({feature, prior.to(feature.dtype()) / scale}, 1);  // (B, E + 4 | E + 2)
  torch::Tensor delta;
  if (model_->lstm) {
    auto [out, state] = model_->lstm->forward(input.unsqueeze(0), lstm_state_);
    lstm_state_ = state;
    delta = head->forward(out.squeeze(0));
  } else {
    tokens_.push_back(model_->sequence_input->forward(input));
    while (static_cast<int64_t>(tokens_.size()) > config_.disk.baseline.transformer_frames) tokens_.pop_front();
    const auto tokens = model_->sequence_position->forward(torch::stack(std::vector<torch::Tensor>(tokens_.begin(), tokens_.end()), 1));
    delta = head->forward(model_->sequence_encoder->forward(tokens).select(1, -1));
  }
  if (sensed.defined()) return (sensed + delta) * scale;
  return config_.disk.baseline.residual ? prior + delta * scale : delta * scale;
}

DiskSequenceFilter::DiskSequenceFilter(models::DiskModel model, Config config)
    : DiskFeatureFilter(model, std::move(config)), recursion_(model, config_) {}

void DiskSequenceFilter::start(const torch::Tensor& initial_state) {
  prior_ = initial_state.slice(1, 0, 2);
  velocity_ = initial_state.slice(1, 2, 4);
  recursion_.reset();
}

Belief DiskSequenceFilter::update(const torch::Tensor& feature) {
  const auto estimate = recursion_.advance(feature, prior_);
  prior_ = ConstantVelocity::predict_position(estimate, velocity_);
  return {estimate};
}

}  // namespace dnd::filters
