#include "src/core/config/diffusion_config.h"

#include "src/core/check.h"

namespace dnd {

void DiffusionConfig::validate() const {
  if (num_steps < 1) throw ConfigError("diffusion.num_steps", "must be >= 1");
  if (beta_schedule == "linear" && !(0 < beta_start && beta_start < beta_end && beta_end < 1)) {
    throw ConfigError("diffusion.beta_end", "linear schedule needs 0 < beta_start < beta_end < 1");
  }
  if (!(0 < max_beta && max_beta < 1)) throw ConfigError("diffusion.max_beta", "must be in (0, 1)");
  if (!(clip_range > 0)) throw ConfigError("diffusion.clip_range", "must be > 0");
  if (horizon < 1) throw ConfigError("diffusion.horizon", "must be >= 1");
  if (belief_samples < 0 || belief_samples == 1 || belief_samples > 4096)
    throw ConfigError("diffusion.belief_samples", "must be 0 (none) or 2..4096 (a covariance needs two samples)");
  if (estimate_samples < 1) throw ConfigError("diffusion.estimate_samples", "must be >= 1 (1 = one sample)");
  if (loss_noise_draws < 1) throw ConfigError("diffusion.loss_noise_draws", "must be >= 1 (1 = the paper)");
}

}  // namespace dnd
