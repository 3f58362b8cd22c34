#include "models/kitti_baselines.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "src/core/check.h"

namespace dnd::models {
namespace {

namespace nn = torch::nn;

// Linear + ReLU layers of `widths`, then a linear output of `out` units whose weights start N(0, out_std^2)
// (0 = all zero) and bias `out_bias`.
nn::Sequential mlp(int64_t in, const std::vector<int64_t>& widths, int64_t out, double out_std, double out_bias) {
  nn::Sequential s;
  for (const int64_t w : widths) {
    s->push_back(nn::Linear(in, w));
    s->push_back(nn::ReLU());
    in = w;
  }
  nn::Linear last(in, out);
  torch::NoGradGuard no_grad;
  if (out_std > 0) {
    last->weight.normal_(0.0, out_std);
  } else {
    last->weight.zero_();
  }
  last->bias.fill_(out_bias);
  s->push_back(last);
  return s;
}

// b with (b^2 + floor) = initial std^2 (K units), so the first variances are the configured ones.
torch::Tensor variance_bias(const std::vector<double>& stds, double floor) {
  std::vector<double> b;
  for (const double s : stds) b.push_back(std::sqrt(std::max(s * s - floor, 1e-12)));
  return torch::tensor(b, torch::kFloat32);
}

}  // namespace

KittiBaselineHeadsImpl::KittiBaselineHeadsImpl(const KittiConfig& config, int64_t feature_dim,
                                               const KittiBaselineParts& parts)
    : heteroscedastic_r(config.baseline.heteroscedastic_r),
      heteroscedastic_q(config.baseline.heteroscedastic_q && parts.state_dependent_q),
      learned_process(config.baseline.learned_process && parts.process_residual),
      noise_floor(config.baseline.noise_floor) {
  const auto& b = config.baseline;
  if (parts.noise_models) {
    if (heteroscedastic_r) {
      observation_noise = register_module("observation_noise", nn::Linear(feature_dim, 2));
      torch::NoGradGuard no_grad;
      observation_noise->weight.normal_(0.0, 1e-3);
      observation_noise->bias.fill_(1e-3);
    }
    observation_bias = register_parameter("observation_bias", variance_bias(b.r_init_std, noise_floor));
    if (heteroscedastic_q) process_noise = register_module("process_noise", mlp(2, {32, 32}, 5, 1e-3, 1e-3));
    process_bias = register_parameter("process_bias", variance_bias(b.q_init_std, noise_floor));
    if (learned_process) process_residual = register_module("process_residual", mlp(4, {32, 64, 64}, 5, 0.0, 0.0));
    if (parts.likelihood) likelihood = register_module("likelihood", mlp(feature_dim + 2, {128, 128}, 1, 0.01, 0.0));
  }
  if (parts.lstm == KittiLstm::kDynamics) {
    lstm_cell = register_module("lstm_cell", nn::LSTMCell(feature_dim + 9, b.lstm_units));
    decoder = register_module("decoder", mlp(b.lstm_units, {128, 64}, 20, 1e-3, 0.0));
    covariance_bias = register_parameter("covariance_bias", torch::ones({5}));
  } else if (parts.lstm == KittiLstm::kUnidirectional) {
    lstm_cell = register_module("lstm_cell", nn::LSTMCell(feature_dim, b.lstm_uni_units));
    decoder = register_module("decoder", mlp(b.lstm_uni_units, {64}, 4, 0.01, 0.0));
    torch::NoGradGuard no_grad;  // the heading atan2(s, c) starts at 0: c = 1
    decoder->ptr<nn::LinearImpl>(decoder->size() - 1)->bias[3].fill_(1.0);
  }
  DND_CHECK(parts.noise_models || parts.lstm != KittiLstm::kNone,
            "KittiBaselineHeads: kitti.method ", config.method, " has no baseline parts");
}

torch::Tensor KittiBaselineHeadsImpl::observation_variances(const torch::Tensor& feature) {
  DND_CHECK(observation_bias.defined(), "KittiBaselineHeads: this method has no observation noise");
  auto a = observation_bias.unsqueeze(0).expand({feature.size(0), 2});
  if (heteroscedastic_r) a = a + observation_noise->forward(feature);
  return a.pow(2) + noise_floor;
}

torch::Tensor KittiBaselineHeadsImpl::process_variances(const torch::Tensor& normalized_velocities) {
  DND_CHECK(process_bias.defined(), "KittiBaselineHeads: this method has no process noise");
  auto a = process_bias.unsqueeze(0).expand({normalized_velocities.size(0), 5});
  if (heteroscedastic_q) a = a + process_noise->forward(normalized_velocities);
  return a.pow(2) + noise_floor;
}

torch::Tensor KittiBaselineHeadsImpl::process_correction(const torch::Tensor& features_4) {
  if (!learned_process) return torch::zeros({features_4.size(0), 5}, features_4.options());
  return process_residual->forward(features_4);
}

torch::Tensor KittiBaselineHeadsImpl::log_likelihood(const torch::Tensor& feature,
                                                     const torch::Tensor& normalized_velocities) {
  DND_CHECK(likelihood, "KittiBaselineHeads: only the particle filter has a learned likelihood");
  const int64_t batch = normalized_velocities.size(0), n = normalized_velocities.size(1);
  const auto f = feature.unsqueeze(1).expand({batch, n, feature.size(1)});
  auto out = likelihood->forward(torch::cat({f, normalized_velocities}, 2)).squeeze(2);
  return torch::where(torch::isfinite(out), out.clamp_min(-20.0), torch::full_like(out, -30.0));
}

void KittiBaselineHeadsImpl::start_noise_at(const std::vector<double>& q_std, const std::vector<double>& r_std) {
  DND_CHECK(process_bias.defined() && observation_bias.defined(), "KittiBaselineHeads: this method has no noise models");
  DND_CHECK(q_std.size() == 5 && r_std.size() == 2, "KittiBaselineHeads::start_noise_at: needs 5 and 2 stds, got ",
            q_std.size(), " and ", r_std.size());
  torch::NoGradGuard no_grad;
  process_bias.copy_(variance_bias(q_std, noise_floor));
  observation_bias.copy_(variance_bias(r_std, noise_floor));
}

std::vector<std::pair<std::string, double>> KittiBaselineHeadsImpl::monitored_values() const {
  std::vector<std::pair<std::string, double>> values;
  torch::NoGradGuard no_grad;
  auto add_stds = [&](const torch::Tensor& bias, const std::vector<std::string>& names) {
    if (!bias.defined()) return;
    const auto stds = (bias.pow(2) + noise_floor).sqrt().to(torch::kCPU);
    for (size_t i = 0; i < names.size(); ++i) {
      values.emplace_back(names[i], stds[static_cast<int64_t>(i)].item<double>());
    }
  };
  auto add_largest_weight = [&](const std::string& name, const torch::nn::Module* net) {
    if (!net) return;
    double largest = 0;
    for (const auto& p : net->named_parameters()) {
      if (p.key().find("weight") == std::string::npos) continue;
      largest = std::max(largest, p.value().abs().max().item<double>());
    }
    values.emplace_back(name, largest);
  };
  add_stds(observation_bias, {"r_std_v", "r_std_omega"});
  add_stds(process_bias, {"q_std_x", "q_std_y", "q_std_theta", "q_std_v", "q_std_omega"});
  add_largest_weight("r_weight_max", observation_noise.is_empty() ? nullptr : observation_noise.get());
  add_largest_weight("q_weight_max", process_noise.is_empty() ? nullptr : process_noise.get());
  add_largest_weight("residual_weight_max", process_residual.is_empty() ? nullptr : process_residual.get());
  return values;
}

}  // namespace dnd::models
