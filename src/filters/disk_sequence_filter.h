// The learned sequence models of the disk table (docs/design.md §7), both over the per-frame sensor
// feature f_t = ViNT(frames t-6, t-4, t-2, t) (B, E) and the prior x_hat_t = x_{t-1} + v (ConstantVelocity):
//   lstm         input [f_t, x_hat_t / position_scale] -> LSTM (disk.baseline.lstm_hidden, lstm_layers) ->
//                output_layer -> delta_t
//   transformer  token_t = sequence_input([f_t, x_hat_t / position_scale]); the tokens of the last
//                disk.baseline.transformer_frames steps (+ position encoding) -> pre-norm encoder layers ->
//                output_layer of the newest token -> delta_t. Causal: only steps <= t are tokens.
// The estimate is x_t = x_hat_t + delta_t * position_scale with disk.baseline.residual (the "with dynamics"
// form), else delta_t * position_scale. Trained by backpropagation through time over windows (stage 3).
// With disk.baseline.sensor_head the input also holds the sensor's position z_t = output_layer(f_t) (the
// VinT (w.o. pred) head, normalised), delta_t comes from sequence_head (zero at the start) and corrects the
// sensor: x_t = (z_t + delta_t) * position_scale, so that training starts from the sensor alone; the prior
// x_hat_t is an input, from which the model learns where to follow the dynamics instead (occlusions).
#pragma once

#include <deque>
#include <string>
#include <tuple>

#include "models/disk_model.h"
#include "src/core/config.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/filter.h"

namespace dnd::filters {

// The recursion on encoded features, differentiable (training) or not (the filter).
class DiskSequenceRecursion {
 public:
  DiskSequenceRecursion(models::DiskModel model, const Config& config);
  void reset();
  // feature (B, E), prior (B, 2) pixels -> estimate (B, 2) pixels.
  torch::Tensor advance(const torch::Tensor& feature, const torch::Tensor& prior);

 private:
  models::DiskModel model_;
  Config config_;
  c10::optional<std::tuple<torch::Tensor, torch::Tensor>> lstm_state_;
  std::deque<torch::Tensor> tokens_;  // transformer: (B, E) each, oldest first
};

class DiskSequenceFilter : public DiskFeatureFilter {
 public:
  DiskSequenceFilter(models::DiskModel model, Config config);

 private:
  void start(const torch::Tensor& initial_state) override;
  Belief update(const torch::Tensor& feature) override;
  int64_t state_columns() const override { return 2; }  // mean (B, 2) pixels

  DiskSequenceRecursion recursion_;
  torch::Tensor prior_, velocity_;
};

}  // namespace dnd::filters
