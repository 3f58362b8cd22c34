#include "src/filters/kitti_smoother.h"

#include <torch/torch.h>

#include "datasets/kitti_dataset.h"
#include "src/filters/kitti_filter_math.h"

namespace dnd::filters {

using torch::indexing::Slice;

KittiSmoother::KittiSmoother(models::KittiModel model, Config config, at::Generator generator)
    : KittiBaselineFilter(std::move(model), std::move(config), std::move(generator)) {}

void KittiSmoother::begin(const torch::Tensor& initial_state, bool /*training*/) {
  initial_ = initial_state;
  features_.clear();
}

Belief KittiSmoother::advance(const torch::Tensor& feature) {
  features_.push_back(feature);
  const auto window = rollout(torch::stack(features_), initial_, false).means;
  return {window[window.size(0) - 1]};
}

KittiRollout KittiSmoother::rollout(const torch::Tensor& features, const torch::Tensor& initial_state,
                                    bool /*training*/) {
  // The starting guess: the sensor's velocities integrated by the unicycle from x_0.
  std::vector<torch::Tensor> guess;
  auto state = initial_state;
  for (int64_t t = 0; t < features.size(0); ++t) {
    const auto z = observation(features[t]).first;
    state = torch::cat({unicycle_.predict(state).narrow(1, 0, 3), z}, 1);
    guess.push_back(state);
  }
  initial_ = initial_state;
  return {solve(features, initial_state, torch::stack(guess), config_.kitti.baseline.smoother_iterations_eval)};
}

torch::Tensor KittiSmoother::solve(const torch::Tensor& features, const torch::Tensor& initial_state,
                                   torch::Tensor guess, int64_t iterations) {
  const int64_t length = features.size(0), batch = features.size(1);
  const auto flat_features = features.flatten(0, 1);
  auto [z, r] = observation(flat_features);
  const auto f64 = torch::kFloat64;
  z = z.view({length, batch, 2}).transpose(0, 1).to(f64);                            // (B, T, 2)
  const auto vision_precision = (1.0 / r).view({length, batch, 2}).transpose(0, 1).to(f64);
  const auto q = process_variances(initial_state.narrow(0, 0, 1)).squeeze(0).to(f64);  // constant (5,)
  const auto dynamics_precision = 1.0 / q;
  auto x = guess.transpose(0, 1).to(f64);  // (B, T, 5)
  const auto x0 = initial_state.to(f64).unsqueeze(1);
  const auto diag_t = torch::arange(length, torch::TensorOptions(torch::kLong).device(device_));
  for (int64_t it = 0; it < iterations; ++it) {
    const auto previous = torch::cat({x0, x.narrow(1, 0, length - 1)}, 1);                   // (B, T, 5)
    const auto predicted = wrap_state(unicycle_.predict(previous.reshape({-1, 5})).view({batch, length, 5}));
    const auto jacobian = unicycle_jacobian(previous.reshape({-1, 5}), unicycle_.dt()).view({batch, length, 5, 5});
    const auto e = state_difference(x, predicted);                                            // (B, T, 5)
    auto rv = x.narrow(2, 3, 2) - z;
    rv = torch::stack({rv.select(2, 0), datasets::wrap_angle(rv.select(2, 1))}, 2);          // (B, T, 2)
    // Normal equations A dx = -g of 1/2 sum e^T Lq e + 1/2 sum rv^T Lr rv over x_1..x_T.
    const auto lq = torch::diag_embed(dynamics_precision);                                    // (5, 5)
    const auto vision_block =
        torch::diag_embed(torch::cat({torch::zeros({batch, length, 3}, x.options()), vision_precision}, 2));
    // The factor of x_{t+1} pulls on x_t through its Jacobian F_{t+1} (at x_t): F^T Lq F on the diagonal.
    const auto next_f = jacobian.narrow(1, 1, length - 1);                                   // (B, T-1, 5, 5)
    const auto ftlf = torch::matmul(torch::matmul(next_f.transpose(2, 3), lq), next_f);
    auto diagonal = lq + vision_block;
    diagonal = diagonal + torch::cat({ftlf, torch::zeros({batch, 1, 5, 5}, x.options())}, 1);
    const auto below = -torch::matmul(lq, next_f);  // block (t+1, t)
    auto blocks = torch::zeros({batch, length, length, 5, 5}, x.options());
    blocks.index_put_({Slice(), diag_t, diag_t}, diagonal);
    if (length > 1) {
      const auto lo = diag_t.narrow(0, 0, length - 1), hi = diag_t.narrow(0, 1, length - 1);
      blocks.index_put_({Slice(), hi, lo}, below);
      blocks.index_put_({Slice(), lo, hi}, below.transpose(2, 3));
    }
    const auto a = blocks.permute({0, 1, 3, 2, 4}).reshape({batch, 5 * length, 5 * length});
    auto g = torch::matmul(e.unsqueeze(2), lq).squeeze(2);                                    // Lq e_t
    g = g + torch::cat({torch::zeros({batch, length, 3}, x.options()), vision_precision * rv}, 2);
    const auto back = -torch::matmul((torch::matmul(e.narrow(1, 1, length - 1).unsqueeze(2), lq)), next_f)
                           .squeeze(2);  // -(F_{t+1}^T Lq e_{t+1})^T
    g = g + torch::cat({back, torch::zeros({batch, 1, 5}, x.options())}, 1);
    const auto root = torch::linalg::cholesky(a);
    const auto step = torch::cholesky_solve(-g.reshape({batch, 5 * length, 1}), root).view({batch, length, 5});
    x = wrap_state(x + step);
  }
  return x.transpose(0, 1).to(torch::kFloat32);
}

}  // namespace dnd::filters
