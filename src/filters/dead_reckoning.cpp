#include "src/filters/dead_reckoning.h"

#include <torch/torch.h>

#include "src/core/check.h"

namespace dnd::filters {

DeadReckoning::DeadReckoning(std::shared_ptr<const ProcessModel> process, int64_t first_time,
                             bool initial_at_first_time)
    : process_(std::move(process)), first_time_(first_time), initial_at_first_time_(initial_at_first_time) {}

void DeadReckoning::reset(const torch::Tensor& initial_state) {
  DND_CHECK(initial_state.dim() == 2 && initial_state.size(1) == process_->state_dim(),
            "DeadReckoning::reset: initial state must be (B, ", process_->state_dim(), "), got ",
            initial_state.sizes());
  state_ = initial_state.to(torch::kFloat32);
  time_ = 0;
}

Belief DeadReckoning::step(const torch::Tensor& /*observation*/) {
  DND_CHECK(state_.defined(), "DeadReckoning::step before reset");
  const int64_t t = time_++;
  const bool predict = initial_at_first_time_ ? t > first_time_ : t >= first_time_;
  if (predict) state_ = process_->predict(state_);
  return {state_.clone()};
}

}  // namespace dnd::filters
