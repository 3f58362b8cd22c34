#include "src/core/config/toy_config.h"

#include <cmath>

#include "src/core/check.h"

namespace dnd {

void ToyConfig::validate() const {
  if (!(mode_std > 0)) throw ConfigError("toy.mode_std", "must be > 0");
  if (!(mode_offset >= 0)) throw ConfigError("toy.mode_offset", "must be >= 0");
  if (!(cond_low < cond_high)) throw ConfigError("toy.cond_high", "needs toy.cond_low < toy.cond_high");
  if (!std::isfinite(mean_offset) || !std::isfinite(mean_slope))
    throw ConfigError("toy.mean_slope", "mean_offset and mean_slope must be finite");
  if (eval_samples < 2) throw ConfigError("toy.eval_samples", "must be >= 2");
}

}  // namespace dnd
