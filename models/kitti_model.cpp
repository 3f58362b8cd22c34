#include "models/kitti_model.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <cmath>

#include "src/core/check.h"

namespace dnd::models {

KittiModelImpl::KittiModelImpl(const Config& config, const KittiParts& parts)
    : condition_on_pose_(config.kitti.condition_on_pose),
      prior_present_flag_(config.kitti.prior_present_flag),
      pose_offset_{config.kitti.condition_pose_offset[0], config.kitti.condition_pose_offset[1],
                   config.kitti.condition_pose_offset[2] * M_PI / 180.0} {
  const auto& data = config.kitti.data;
  sensor = register_module("sensor", KittiSensorCnn(config.model.kitti_cnn, data.image_height,
                                                    data.image_width));
  if (parts.diffusion_update) {
    fusion = register_module("fusion", StateFusion(config.model.fusion, config.model.kitti_cnn.feature_dim,
                                                   prior_present_flag_ ? 6 : 5));
    update = DiffusionUpdate(config.model.unet, config.diffusion);
    register_module("noise_pred_net", update->unet);
  } else {
    heads = register_module("filter", KittiBaselineHeads(config.kitti, config.model.kitti_cnn.feature_dim,
                                                         parts.baseline));
  }
  observation_mean = register_buffer("observation_mean", torch::zeros({6}));
  observation_std = register_buffer("observation_std", torch::ones({6}));
  state_mean = register_buffer("state_mean", torch::zeros({5}));
  state_std = register_buffer("state_std", torch::ones({5}));
}

void KittiModelImpl::set_statistics(const torch::Tensor& obs_mean, const torch::Tensor& obs_std,
                                  const torch::Tensor& st_mean, const torch::Tensor& st_std) {
  DND_CHECK(obs_mean.numel() == 6 && obs_std.numel() == 6 && st_mean.numel() == 5 && st_std.numel() == 5,
            "KittiModel::set_statistics: needs 6 observation and 5 state values");
  DND_CHECK((obs_std > 0).all().item<bool>() && (st_std > 0).all().item<bool>(),
            "KittiModel::set_statistics: standard deviations must be > 0");
  torch::NoGradGuard no_grad;
  const auto opts = observation_mean.options();
  observation_mean.copy_(obs_mean.to(opts).flatten());
  observation_std.copy_(obs_std.to(opts).flatten());
  state_mean.copy_(st_mean.to(opts).flatten());
  state_std.copy_(st_std.to(opts).flatten());
}

torch::Tensor KittiModelImpl::normalize_observations(const torch::Tensor& obs) const {
  return (obs - observation_mean.view({1, 6, 1, 1})) / observation_std.view({1, 6, 1, 1});
}

torch::Tensor KittiModelImpl::normalize_state(const torch::Tensor& state) const {
  return (state - state_mean) / state_std;
}

torch::Tensor KittiModelImpl::denormalize_velocities(const torch::Tensor& v) const {
  return v * state_std.slice(0, 3, 5) + state_mean.slice(0, 3, 5);
}

torch::Tensor KittiModelImpl::normalize_velocities(const torch::Tensor& v) const {
  return (v - state_mean.slice(0, 3, 5)) / state_std.slice(0, 3, 5);
}

torch::Tensor KittiModelImpl::encode(const torch::Tensor& observations) {
  return sensor->forward(normalize_observations(observations));
}

torch::Tensor KittiModelImpl::condition(const torch::Tensor& feature, const torch::Tensor& normalized_state,
                                        const torch::Tensor& prior_present) {
  DND_CHECK(fusion, "KittiModel::condition: this model (a baseline's) has no diffusion update");
  DND_CHECK(normalized_state.dim() == 2 && normalized_state.size(1) == 5,
            "KittiModel::condition: the normalised state must be (B, 5), got ", normalized_state.sizes());
  auto state = normalized_state;
  if (!condition_on_pose_) {
    state = torch::cat({torch::zeros_like(state.slice(1, 0, 3)), state.slice(1, 3, 5)}, 1);
  } else if (pose_offset_[0] != 0 || pose_offset_[1] != 0 || pose_offset_[2] != 0) {
    state = state + torch::tensor({pose_offset_[0], pose_offset_[1], pose_offset_[2], 0.0, 0.0}, state.options()) /
                        state_std;
  }
  if (prior_present_flag_) {
    const auto flag = prior_present.defined() ? prior_present.to(state.options()).view({-1, 1})
                                              : torch::ones({state.size(0), 1}, state.options());
    DND_CHECK(flag.size(0) == state.size(0), "KittiModel::condition: prior_present has ", flag.size(0),
              " rows for ", state.size(0), " states");
    state = torch::cat({state, flag}, 1);
  }
  return fusion->forward(feature, state);
}

namespace {

std::string with_thousands(int64_t n) {
  std::string digits = std::to_string(n), out;
  for (size_t i = 0; i < digits.size(); ++i) {
    if (i > 0 && (digits.size() - i) % 3 == 0) out += ',';
    out += digits[i];
  }
  return out;
}

}  // namespace

std::string kitti_parameter_report(KittiModelImpl& model) {
  const int64_t cnn = count_parameters(*model.sensor);
  if (!model.update) {
    const int64_t heads = count_parameters(*model.heads);
    return fmt::format("parameters: sensor CNN {} | filter {} | total {}", with_thousands(cnn),
                       with_thousands(heads), with_thousands(cnn + heads));
  }
  const int64_t fusion = count_parameters(*model.fusion), unet = count_parameters(*model.update->unet);
  return fmt::format("parameters: sensor CNN {} | fusion MLP {} | U-Net {} | total {}", with_thousands(cnn),
                     with_thousands(fusion), with_thousands(unet), with_thousands(cnn + fusion + unet));
}

}  // namespace dnd::models
