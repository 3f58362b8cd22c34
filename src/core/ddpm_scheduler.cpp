#include "src/core/ddpm_scheduler.h"

#include "src/core/constants.h"

#include <ATen/ATen.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "src/core/check.h"

namespace dnd {
namespace {

// Nichol & Dhariwal's cosine schedule: abar(s) = cos^2(((s + 0.008) / 1.008) * pi / 2), computed in double.
std::vector<double> cosine_betas(int64_t k_steps, double max_beta) {
  auto abar = [](double s) {
    const double c = std::cos((s + 0.008) / 1.008 * kPi / 2.0);
    return c * c;
  };
  std::vector<double> betas(static_cast<size_t>(k_steps));
  for (int64_t i = 0; i < k_steps; ++i) {
    const double t1 = static_cast<double>(i) / static_cast<double>(k_steps);
    const double t2 = static_cast<double>(i + 1) / static_cast<double>(k_steps);
    betas[static_cast<size_t>(i)] = std::min(1.0 - abar(t2) / abar(t1), max_beta);
  }
  return betas;
}

// Whether step() may run as one loop: float32 CPU tensors of one shape, no gradient recorded (the loop reads
// contiguous copies where they are views, as the U-Net's transposed output is).
bool plain_cpu_floats(const torch::Tensor& eps, const torch::Tensor& sample, const torch::Tensor& noise) {
  for (const auto* t : {&eps, &sample, &noise}) {
    if (!t->device().is_cpu() || t->scalar_type() != torch::kFloat32 || t->sizes() != sample.sizes()) return false;
  }
  return !(at::GradMode::is_enabled() && (eps.requires_grad() || sample.requires_grad() || noise.requires_grad()));
}

}  // namespace

DdpmScheduler::DdpmScheduler(const DiffusionConfig& config)
    : num_steps_(config.num_steps), clip_sample_(config.clip_sample),
      deterministic_(config.sampler == "ddim"),
      clip_range_(config.clip_range) {
  DND_CHECK(num_steps_ >= 1, "diffusion.num_steps must be >= 1, got ", num_steps_);
  if (config.beta_schedule == "squaredcos_cap_v2") {
    betas_ = torch::tensor(cosine_betas(num_steps_, config.max_beta), torch::kFloat64).to(torch::kFloat32);
  } else if (config.beta_schedule == "linear") {
    betas_ = torch::linspace(config.beta_start, config.beta_end, num_steps_, torch::kFloat32);
  } else {
    throw ConfigError("diffusion.beta_schedule",
                      "'" + config.beta_schedule + "' is not squaredcos_cap_v2 or linear");
  }
  alphas_ = 1.0 - betas_;
  alphas_cumprod_ = torch::cumprod(alphas_, 0);
  const float* values = alphas_cumprod_.data_ptr<float>();
  alphas_cumprod_values_.assign(values, values + num_steps_);
}

double DdpmScheduler::alpha_cumprod_at(int64_t k) const {
  return k < 0 ? 1.0 : alphas_cumprod_values_[static_cast<size_t>(k)];
}

double DdpmScheduler::sigma(int64_t k) const {
  DND_CHECK(0 <= k && k < num_steps_, "diffusion step ", k, " outside [0, ", num_steps_, ")");
  if (k == 0) return 0.0;
  const double abar = alpha_cumprod_at(k), abar_prev = alpha_cumprod_at(k - 1);
  const double beta = 1.0 - abar / abar_prev;
  return std::sqrt(std::max((1.0 - abar_prev) / (1.0 - abar) * beta, 1e-20));
}

torch::Tensor DdpmScheduler::add_noise(const torch::Tensor& x0, const torch::Tensor& noise,
                                       const torch::Tensor& timesteps) const {
  DND_CHECK(x0.sizes() == noise.sizes(), "add_noise: x0 ", x0.sizes(), " and noise ", noise.sizes(),
            " differ");
  DND_CHECK(timesteps.dim() == 1 && timesteps.size(0) == x0.size(0), "add_noise: timesteps must be (B,) = (",
            x0.size(0), ",), got ", timesteps.sizes());
  std::vector<int64_t> shape(static_cast<size_t>(x0.dim()), 1);
  shape[0] = x0.size(0);
  const auto abar = alphas_cumprod_.to(x0.device()).index_select(0, timesteps.to(x0.device())).to(x0.dtype());
  const auto a = abar.sqrt().view(shape), s = (1.0 - abar).sqrt().view(shape);
  return a * x0 + s * noise;
}

torch::Tensor DdpmScheduler::predict_x0(const torch::Tensor& eps_pred, int64_t k,
                                        const torch::Tensor& sample) const {
  DND_CHECK(0 <= k && k < num_steps_, "diffusion step ", k, " outside [0, ", num_steps_, ")");
  const double abar = alpha_cumprod_at(k);
  auto x0 = (sample - std::sqrt(1.0 - abar) * eps_pred) / std::sqrt(abar);
  return clip_sample_ ? x0.clamp(-clip_range_, clip_range_) : x0;
}

torch::Tensor DdpmScheduler::step(const torch::Tensor& eps_pred, int64_t k, const torch::Tensor& sample,
                                  const torch::Tensor& noise) const {
  DND_CHECK(eps_pred.sizes() == sample.sizes(), "step: prediction ", eps_pred.sizes(), " and sample ",
            sample.sizes(), " differ");
  DND_CHECK(0 <= k && k < num_steps_, "diffusion step ", k, " outside [0, ", num_steps_, ")");
  const double abar = alpha_cumprod_at(k), abar_prev = alpha_cumprod_at(k - 1);
  const double alpha = abar / abar_prev, beta = 1.0 - alpha;
  const double x0_coeff = std::sqrt(abar_prev) * beta / (1.0 - abar);
  const double sample_coeff = std::sqrt(alpha) * (1.0 - abar_prev) / (1.0 - abar);
  if (k > 0) {
    DND_CHECK(deterministic_ || (noise.defined() && noise.sizes() == sample.sizes()), "step: noise of shape ",
              sample.sizes(), " needed for k = ", k);
  }
  if (!deterministic_ && plain_cpu_floats(eps_pred, sample, k > 0 ? noise : sample)) {
    // The ops below as one loop, each value rounded to float after every operation as LibTorch's ops round it
    // (CMakeLists.txt builds this file with -ffp-contract=off: no fused multiply-adds), so the result is
    // the same to the bit; at the filter's batch 1 the ops' dispatch was most of a step's cost.
    const float eps_scale = static_cast<float>(std::sqrt(1.0 - abar));
    const float x0_divisor = static_cast<float>(std::sqrt(abar));
    const float low = static_cast<float>(-clip_range_), high = static_cast<float>(clip_range_);
    const float a = static_cast<float>(x0_coeff), b = static_cast<float>(sample_coeff);
    const float noise_scale = k > 0 ? static_cast<float>(sigma(k)) : 0.0f;
    const auto eps_values = eps_pred.contiguous(), sample_values = sample.contiguous();
    const auto noise_values = k > 0 ? noise.contiguous() : torch::Tensor();
    auto prev = torch::empty(sample.sizes(), sample.options());
    const float* e = eps_values.data_ptr<float>();
    const float* x = sample_values.data_ptr<float>();
    const float* z = k > 0 ? noise_values.data_ptr<float>() : nullptr;
    float* out = prev.data_ptr<float>();
    for (int64_t i = 0, n = sample.numel(); i < n; ++i) {
      float x0 = (x[i] - eps_scale * e[i]) / x0_divisor;
      if (clip_sample_) x0 = std::min(std::max(x0, low), high);
      const float mean = a * x0 + b * x[i];
      out[i] = z ? mean + noise_scale * z[i] : mean;
    }
    return prev;
  }
  const auto x0 = predict_x0(eps_pred, k, sample);
  if (deterministic_) {
    // The noise direction that, with the clipped x0, gives back x_k: eps itself where nothing was clipped.
    const auto eps = (sample - std::sqrt(abar) * x0) / std::sqrt(1.0 - abar);
    return std::sqrt(abar_prev) * x0 + std::sqrt(1.0 - abar_prev) * eps;
  }
  auto prev = x0_coeff * x0 + sample_coeff * sample;
  if (k > 0) prev = prev + sigma(k) * noise;
  return prev;
}

}  // namespace dnd
