// Learning rate per optimiser step: linear warm-up to the peak, then cosine decay to zero (docs/design.md
// §2; stepped once per optimiser step, unlike the reference's double stepping).
#pragma once

#include <cmath>
#include <cstdint>

#include "src/core/constants.h"

namespace dnd {

// step: 0-based optimiser step; total_steps: steps in the run; warmup_steps: steps of the ramp.
inline double warmup_cosine_lr(double peak_lr, int64_t step, int64_t warmup_steps, int64_t total_steps) {
  if (step < warmup_steps) return peak_lr * static_cast<double>(step + 1) / static_cast<double>(warmup_steps);
  const int64_t decay_steps = std::max<int64_t>(1, total_steps - warmup_steps);
  const double progress =
      std::min(1.0, static_cast<double>(step - warmup_steps) / static_cast<double>(decay_steps));
  return peak_lr * 0.5 * (1.0 + std::cos(kPi * progress));
}

}  // namespace dnd
