// The toy task that checks the update step alone.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dnd {

// Toy conditional distribution used to check that the diffusion update learns: c ~ U[cond_low, cond_high] and
// x | c an equal mixture of N(mean(c) - mode_offset, mode_std^2) and N(mean(c) + mode_offset, mode_std^2),
// mean(c) = mean_offset + mean_slope * c (mode_offset 0 gives a single Gaussian).
struct ToyConfig {
  double mean_offset = 0.0;
  double mean_slope = 0.4;
  double mode_offset = 0.4;
  double mode_std = 0.08;
  double cond_low = -1.0;
  double cond_high = 1.0;
  std::vector<double> eval_conditions = {-0.8, 0.0, 0.8};
  int64_t eval_samples = 2000;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("mean_offset", mean_offset, "mean of x at c = 0");
    v.field("mean_slope", mean_slope, "d mean / d c");
    v.field("mode_offset", mode_offset, "distance of each mode from the mean; 0 = one Gaussian");
    v.field("mode_std", mode_std, "std of each mode");
    v.field("cond_low", cond_low, "lowest condition value");
    v.field("cond_high", cond_high, "highest condition value");
    v.field("eval_conditions", eval_conditions, "conditions at which samples are compared with the truth");
    v.field("eval_samples", eval_samples, "samples drawn per evaluation condition");
  }
};

}  // namespace dnd
