// The process model alone: the reference row of both tables. Reads no observation.
//   disk   (ConstantVelocity, first_time t0): the initial state is the belief at t0, so x_t = x_t0 + v (t - t0)
//   kitti  (Unicycle, first_time 0): the initial state is the sample before the first observation, so every
//          step predicts once
#pragma once

#include <memory>
#include <string>

#include "src/filters/filter.h"
#include "src/filters/process_models.h"

namespace dnd::filters {

class DeadReckoning : public Filter {
 public:
  // `initial_at_first_time`: the initial state is the belief at first_time (disk) rather than one step
  // before the first observation (kitti).
  DeadReckoning(std::shared_ptr<const ProcessModel> process, int64_t first_time, bool initial_at_first_time);
  std::string name() const override { return "dead_reckoning"; }
  int64_t first_time() const override { return first_time_; }
  void reset(const torch::Tensor& initial_state) override;  // (B, D)
  Belief step(const torch::Tensor& observation) override;   // ignores the observation -> mean (B, D)

 private:
  std::shared_ptr<const ProcessModel> process_;
  int64_t first_time_;
  bool initial_at_first_time_;
  torch::Tensor state_;
  int64_t time_ = 0;
};

}  // namespace dnd::filters
