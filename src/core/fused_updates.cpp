#include "src/core/fused_updates.h"

#include <ATen/Parallel.h>
#include <c10/util/string_utils.h>
#include <torch/torch.h>

#include <cmath>
#include <cstdint>
#include <mutex>
#include <optional>
#include <vector>

#include "src/core/cpu_clones.h"

namespace dnd {
namespace {

// How LibTorch's float kernels round a product-and-add: `add_fma`, self + alpha * other (add_ with alpha) as
// one FMA; `addcmul_fma`, self + (value * t1) * t2 (addcmul_) with its last product and sum as one FMA.
struct Rounding {
  bool add_fma = true;
  bool addcmul_fma = false;
};

struct AdamWScalars {
  bool decay = false;
  float decay_factor = 1, beta1 = 0, one_minus_beta1 = 0, beta2 = 0, one_minus_beta2 = 0, bias2_sqrt = 1, eps = 0,
        neg_step = 0;
};

// This file is compiled with -ffp-contract=off: every product and sum below rounds on its own unless it is
// an explicit fmaf.
DND_CPU_CLONES void adamw_pass(float* __restrict p, const float* __restrict g, float* __restrict m,
                               float* __restrict v, int64_t n, AdamWScalars s, Rounding r) {
  for (int64_t i = 0; i < n; ++i) {
    float pi = p[i];
    if (s.decay) pi = pi * s.decay_factor;                 // p.mul_(1 - lr * weight_decay)
    const float gi = g[i];
    float mi = m[i] * s.beta1;                             // exp_avg.mul_(beta1)
    mi = r.add_fma ? __builtin_fmaf(gi, s.one_minus_beta1, mi) : mi + s.one_minus_beta1 * gi;  // .add_(g, 1 - beta1)
    float vi = v[i] * s.beta2;                             // exp_avg_sq.mul_(beta2)
    const float scaled = s.one_minus_beta2 * gi;           // .addcmul_(g, g, 1 - beta2)
    vi = r.addcmul_fma ? __builtin_fmaf(scaled, gi, vi) : vi + scaled * gi;
    const float denominator = __builtin_sqrtf(vi) / s.bias2_sqrt + s.eps;  // (sqrt() / sqrt(bc2)).add_(eps)
    p[i] = pi + s.neg_step * mi / denominator;             // p.addcdiv_(exp_avg, denom, -lr / bc1)
    m[i] = mi;
    v[i] = vi;
  }
}

DND_CPU_CLONES void ema_pass(float* __restrict average, const float* __restrict value, int64_t n, float decay,
                             float one_minus_decay, bool add_fma) {
  for (int64_t i = 0; i < n; ++i) {
    const float a = average[i] * decay;
    average[i] = add_fma ? __builtin_fmaf(value[i], one_minus_decay, a) : a + one_minus_decay * value[i];
  }
}

// Elements per thread's chunk: as LibTorch's elementwise ops split (at::internal::GRAIN_SIZE); the passes are
// elementwise, so the split changes no value.
constexpr int64_t kGrain = 32768;

bool fusable(const torch::Tensor& t) {
  return t.defined() && t.device().is_cpu() && t.scalar_type() == torch::kFloat32 && t.is_contiguous();
}

// The fused step with rounding `r`; false (nothing changed) where a parameter or the options do not allow it.
bool fused_adamw_step(torch::optim::AdamW& optimizer, Rounding r) {
  for (auto& group : optimizer.param_groups()) {
    const auto& options = static_cast<const torch::optim::AdamWOptions&>(group.options());
    if (options.amsgrad()) return false;
    for (const auto& p : group.params()) {
      if (p.grad().defined() && (!fusable(p) || !fusable(p.grad()) || p.grad().is_sparse())) return false;
    }
  }
  torch::NoGradGuard no_grad;
  for (auto& group : optimizer.param_groups()) {
    const auto& options = static_cast<const torch::optim::AdamWOptions&>(group.options());
    const double lr = options.lr();
    const double beta1 = std::get<0>(options.betas()), beta2 = std::get<1>(options.betas());
    for (auto& p : group.params()) {
      if (!p.grad().defined()) continue;
      auto& slot = optimizer.state()[adamw_state_key(p)];
      if (!slot) {
        auto state = std::make_unique<torch::optim::AdamWParamState>();
        state->step(0);
        state->exp_avg(torch::zeros_like(p, torch::MemoryFormat::Preserve));
        state->exp_avg_sq(torch::zeros_like(p, torch::MemoryFormat::Preserve));
        slot = std::move(state);
      }
      auto& state = static_cast<torch::optim::AdamWParamState&>(*slot);
      if (!fusable(state.exp_avg()) || !fusable(state.exp_avg_sq())) {
        state.exp_avg(state.exp_avg().contiguous());
        state.exp_avg_sq(state.exp_avg_sq().contiguous());
      }
      state.step(state.step() + 1);
      const double bias1 = 1 - std::pow(beta1, static_cast<double>(state.step()));
      const double bias2 = 1 - std::pow(beta2, static_cast<double>(state.step()));
      AdamWScalars s;
      s.decay = options.weight_decay() != 0;
      s.decay_factor = static_cast<float>(1 - lr * options.weight_decay());
      s.beta1 = static_cast<float>(beta1);
      s.one_minus_beta1 = static_cast<float>(1 - beta1);
      s.beta2 = static_cast<float>(beta2);
      s.one_minus_beta2 = static_cast<float>(1 - beta2);
      s.bias2_sqrt = static_cast<float>(std::sqrt(bias2));
      s.eps = static_cast<float>(options.eps());
      s.neg_step = static_cast<float>(-(lr / bias1));
      float *param = p.data_ptr<float>(), *m = state.exp_avg().data_ptr<float>(),
            *v = state.exp_avg_sq().data_ptr<float>();
      const float* g = p.grad().data_ptr<float>();
      at::parallel_for(0, p.numel(), kGrain, [&](int64_t begin, int64_t end) {
        adamw_pass(param + begin, g + begin, m + begin, v + begin, end - begin, s, r);
      });
      // As an in-place op would: autograd then refuses a graph that saved the old values.
      p.unsafeGetTensorImpl()->bump_version();
    }
  }
  return true;
}

// Probe tensors of sizes that leave every vector width's remainder, with values of both signs and a spread
// of magnitudes.
std::vector<torch::Tensor> probe_tensors(int64_t seed) {
  auto generator = at::detail::createCPUGenerator(static_cast<uint64_t>(seed));
  std::vector<torch::Tensor> out;
  for (const int64_t n : {1, 5, 8, 13, 16, 31, 64, 100, 1031})
    out.push_back(torch::randn({n}, generator) * torch::exp(torch::randn({n}, generator) * 3));
  return out;
}

std::optional<Rounding> find_adamw_rounding() {
  const std::vector<Rounding> candidates{{true, false}, {true, true}, {false, false}, {false, true}};
  for (const auto& r : candidates) {
    const auto start = probe_tensors(1);
    std::vector<torch::Tensor> a, b;
    for (const auto& t : start) {
      a.push_back(t.clone().requires_grad_(true));
      b.push_back(t.clone().requires_grad_(true));
    }
    // Two groups with different rates, as optim.lr_scales makes them.
    const auto make = [](std::vector<torch::Tensor>& params) {
      const auto options = torch::optim::AdamWOptions(3e-4).betas({0.9, 0.999}).eps(1e-8).weight_decay(0.01);
      std::vector<torch::optim::OptimizerParamGroup> groups;
      groups.emplace_back(std::vector<torch::Tensor>(params.begin(), params.begin() + 4),
                          std::make_unique<torch::optim::AdamWOptions>(options));
      auto scaled = std::make_unique<torch::optim::AdamWOptions>(options);
      scaled->lr(3e-2);
      groups.emplace_back(std::vector<torch::Tensor>(params.begin() + 4, params.end()), std::move(scaled));
      return torch::optim::AdamW(std::move(groups), options);
    };
    auto reference = make(a);
    auto fused = make(b);
    bool same = true;
    for (int64_t step = 0; step < 3 && same; ++step) {
      const auto grads = probe_tensors(10 + step);
      for (size_t i = 0; i < a.size(); ++i) {
        a[i].mutable_grad() = grads[i].clone();
        b[i].mutable_grad() = grads[i].clone();
      }
      reference.step();
      if (!fused_adamw_step(fused, r)) return std::nullopt;
      for (size_t i = 0; i < a.size() && same; ++i) same = torch::equal(a[i].detach(), b[i].detach());
    }
    if (same) return r;
  }
  return std::nullopt;
}

std::optional<bool> find_ema_rounding() {
  torch::NoGradGuard no_grad;
  const auto values = probe_tensors(2);
  for (const bool add_fma : {true, false}) {
    bool same = true;
    auto reference = probe_tensors(3);
    auto fused = probe_tensors(3);
    for (const double decay : {0.0, 0.5, 0.9137, 0.9999}) {
      for (size_t i = 0; i < values.size() && same; ++i) {
        reference[i].mul_(decay).add_(values[i], 1.0 - decay);
        ema_pass(fused[i].data_ptr<float>(), values[i].data_ptr<float>(), values[i].numel(),
                 static_cast<float>(decay), static_cast<float>(1.0 - decay), add_fma);
        same = torch::equal(reference[i], fused[i]);
      }
    }
    if (same) return add_fma;
  }
  return std::nullopt;
}

const std::optional<Rounding>& adamw_rounding() {
  static const std::optional<Rounding> found = find_adamw_rounding();
  return found;
}

const std::optional<bool>& ema_rounding() {
  static const std::optional<bool> found = find_ema_rounding();
  return found;
}

}  // namespace

std::string adamw_state_key(const torch::Tensor& parameter) {
  return c10::guts::to_string(parameter.unsafeGetTensorImpl());
}

void adamw_step(torch::optim::AdamW& optimizer) {
  const auto& rounding = adamw_rounding();
  if (!rounding || !fused_adamw_step(optimizer, *rounding)) optimizer.step();
}

void ema_fold(torch::Tensor& average, const torch::Tensor& value, double decay) {
  const auto& rounding = ema_rounding();
  if (rounding && fusable(average) && fusable(value) && average.sizes() == value.sizes()) {
    float* a = average.data_ptr<float>();
    const float* x = value.data_ptr<float>();
    at::parallel_for(0, average.numel(), kGrain, [&](int64_t begin, int64_t end) {
      ema_pass(a + begin, x + begin, end - begin, static_cast<float>(decay), static_cast<float>(1.0 - decay),
               *rounding);
    });
    average.unsafeGetTensorImpl()->bump_version();
    return;
  }
  torch::NoGradGuard no_grad;
  average.mul_(decay).add_(value, 1.0 - decay);
}

bool fused_adamw_in_use() { return adamw_rounding().has_value(); }
bool fused_ema_in_use() { return ema_rounding().has_value(); }

}  // namespace dnd
