#include "src/filters/sequence_disk_filter.h"

#include <torch/torch.h>

#include <vector>

#include "datasets/disk_dataset.h"
#include "src/core/check.h"
#include "src/filters/process_models.h"

namespace dnd::filters {

DiskSequenceRecursion::DiskSequenceRecursion(models::DiskModel model, const Config& config)
    : model_(std::move(model)), config_(config) {
  DND_CHECK(config.disk.method == "lstm" || config.disk.method == "transformer",
            "DiskSequenceRecursion runs disk.method lstm or transformer, not ", config.disk.method);
}

void DiskSequenceRecursion::reset() {
  lstm_state_.reset();
  tokens_.clear();
}

torch::Tensor DiskSequenceRecursion::advance(const torch::Tensor& feature, const torch::Tensor& prior) {
  const double scale = config_.disk.data.position_scale;
  const auto input = torch::cat({feature, prior.to(feature.dtype()) / scale}, 1);  // (B, E + 2)
  torch::Tensor delta;
  if (config_.disk.method == "lstm") {
    auto [out, state] = model_->lstm->forward(input.unsqueeze(0), lstm_state_);
    lstm_state_ = state;
    delta = model_->output_layer->forward(out.squeeze(0));
  } else {
    tokens_.push_back(model_->sequence_input->forward(input));
    while (static_cast<int64_t>(tokens_.size()) > config_.disk.baseline.transformer_frames) tokens_.pop_front();
    const auto tokens = model_->sequence_position->forward(torch::stack(std::vector<torch::Tensor>(tokens_.begin(), tokens_.end()), 1));
    delta = model_->output_layer->forward(model_->sequence_encoder->forward(tokens).select(1, -1));
  }
  return config_.disk.baseline.residual ? prior + delta * scale : delta * scale;
}

DiskSequenceFilter::DiskSequenceFilter(models::DiskModel model, Config config)
    : model_(model), config_(std::move(config)), recursion_(model, config_), window_(config_.disk.data) {}

int64_t DiskSequenceFilter::first_time() const { return datasets::first_sample_time(config_.disk.data); }

void DiskSequenceFilter::reset(const torch::Tensor& initial_state) {
  DND_CHECK(initial_state.dim() == 2 && initial_state.size(1) == 4,
            "DiskSequenceFilter::reset: initial state must be (B, 4) = [x, y, vx, vy], got ", initial_state.sizes());
  model_->eval();
  const auto device = model_->parameters().front().device();
  prior_ = initial_state.slice(1, 0, 2).to(device, torch::kFloat32);
  velocity_ = initial_state.slice(1, 2, 4).to(device, torch::kFloat32);
  recursion_.reset();
  window_.clear();
  time_ = 0;
}

Belief DiskSequenceFilter::step(const torch::Tensor& frame) {
  DND_CHECK(prior_.defined(), "DiskSequenceFilter::step before reset");
  DND_CHECK(frame.dim() == 4 && frame.size(0) == prior_.size(0) && frame.size(1) == 3,
            "DiskSequenceFilter::step: frame must be (", prior_.size(0), ", 3, S, S), got ", frame.sizes());
  torch::NoGradGuard no_grad;
  const int64_t t = time_++;
  window_.push(encode_images(model_, config_, frame.to(prior_.device())));
  if (t < first_time()) return {prior_.clone()};
  const auto estimate = recursion_.advance(model_->vision_encoder->aggregate(window_.context()), prior_);
  prior_ = ConstantVelocity::predict_position(estimate, velocity_);
  return {estimate};
}

}  // namespace dnd::filters
