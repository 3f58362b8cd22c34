#include "src/core/ema.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>

#include "src/core/check.h"
#include "src/core/fused_updates.h"

namespace dnd {

Ema::Ema(const EmaConfig& config, const torch::nn::Module& model) : config_(config) {
  for (const auto& [name, t] : state_dict(model)) weights_[name] = t.clone();
}

double Ema::decay_at(const EmaConfig& c, int64_t update_count) {
  const int64_t m = std::max<int64_t>(0, update_count - c.update_after_step - 1);
  if (m <= 0) return 0.0;
  const double value = 1.0 - std::pow(1.0 + static_cast<double>(m) / c.inv_gamma, -c.power);
  return std::clamp(value, c.min_decay, c.max_decay);
}

void Ema::update(const torch::nn::Module& model) {
  torch::NoGradGuard no_grad;
  const double decay = decay_at(config_, update_count_);
  for (const auto& p : model.named_parameters(true)) {
    auto& avg = weights_.at(p.key());
    if (p.value().requires_grad()) {
      ema_fold(avg, p.value().detach(), decay);
    } else {
      avg.copy_(p.value());
    }
  }
  for (const auto& b : model.named_buffers(true)) weights_.at(b.key()).copy_(b.value());
  ++update_count_;
}

void Ema::copy_to(torch::nn::Module& target) const {
  load_state_dict(target, weights_, "EMA weights");
}

void Ema::restore(const TensorMap& weights, int64_t update_count, const std::string& source) {
  for (const auto& [name, t] : weights_) {
    const auto it = weights.find(name);
    DND_CHECK(it != weights.end(), source, ": EMA weights lack '", name, "'");
    DND_CHECK(it->second.sizes() == t.sizes(), source, ": EMA '", name, "' has shape ", it->second.sizes(),
              ", model has ", t.sizes());
    t.copy_(it->second);
  }
  DND_CHECK(weights.size() == weights_.size(), source, ": EMA weights hold ", weights.size(),
            " entries, model ", weights_.size());
  update_count_ = update_count;
}

}  // namespace dnd
