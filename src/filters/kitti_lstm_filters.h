// The LSTM rows of the paper's KITTI table over the shared sensor CNN's features (docs/design.md §16).
//   LSTM (dy.)   Kloss et al.'s LSTM "integrated with dynamics": an LSTM cell (kitti.baseline.lstm_units) over
//                concat(feature, [cos theta, sin theta, v, omega] of the initial state (normalised v, omega),
//                the initial variances) with the last two parts given at the first step only and zeros after;
//                a decoder (128, 64) -> 20 gives a residual on the unicycle's prediction,
//                x_t = wrap(f(x_{t-1}) + out[0:5]) (K units), and the covariance L L^T + 0.01 I (K units) with
//                L = the lower triangle of out[5:20] plus a learned diagonal.
//   LSTM (uni.)  Yi et al.'s unidirectional LSTM (kitti.baseline.lstm_uni_units) over the features, a decoder
//                64 -> 4 = (dx, dy, s, c): the pose relative to the window's first sample, (dx, dy) scaled by
//                lstm_uni_position_scale and heading atan2(s, c), composed with that first pose (SE(2)); v and
//                omega of the estimate are the pose's finite differences. No process model.
// Both are causal: the estimate at t depends on the features up to t only.
#pragma once

#include "src/filters/kitti_baseline_filter.h"

namespace dnd::filters {

class KittiLstmFilter : public KittiBaselineFilter {
 public:
  // `dynamics`: LSTM (dy.) (kitti.method lstm_dy), else LSTM (uni.) (lstm_uni).
  KittiLstmFilter(models::KittiModel model, Config config, bool dynamics, at::Generator generator);
  bool has_belief() const override { return dynamics_; }  // LSTM (dy.): its covariance head (B, 5, 5)

 protected:
  void begin(const torch::Tensor& initial_state, bool training) override;
  Belief advance(const torch::Tensor& feature) override;

 private:
  bool dynamics_;
  torch::Tensor hidden_, cell_, state_, first_;
  bool first_step_ = true;
};

}  // namespace dnd::filters
