// The learned parts of the KITTI baseline filters (Kloss et al. 2021; Yi et al. 2021), beside the shared
// sensor CNN of models/kitti_model.h. Which parts exist is the method's (its entry in
// src/filters/kitti_methods.h; docs/design.md §16):
//   noise_models      observation_noise, observation_bias, process_noise (state-dependent Q where
//                     kitti.baseline.heteroscedastic_q and state_dependent_q), process_bias
//   process_residual  the learned correction of the unicycle, where kitti.baseline.learned_process
//   likelihood        the particle filter's learned observation likelihood
//   lstm              kDynamics: lstm_cell (input F + 9), decoder F_LSTM -> 128 -> 64 -> 20, covariance_bias (5);
//                     kUnidirectional: lstm_cell (input F), decoder 64 -> 64 -> 4
// Variances are in K units (m, m, deg, m/s, deg/s; see src/filters/kitti_filter_math.h).
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/rnn.h>

#include <string>
#include <utility>
#include <vector>

#include "src/core/config.h"

namespace dnd::models {

enum class KittiLstm { kNone, kDynamics, kUnidirectional };

// The parts of a KITTI baseline (see above).
struct KittiBaselineParts {
  bool noise_models = false;
  bool state_dependent_q = true;  // with noise_models; false: Q is a learned constant (the smoother)
  bool process_residual = false;
  bool likelihood = false;
  KittiLstm lstm = KittiLstm::kNone;
};

struct KittiBaselineHeadsImpl : torch::nn::Module {
  // feature_dim: the sensor CNN's F.
  KittiBaselineHeadsImpl(const KittiConfig& config, int64_t feature_dim, const KittiBaselineParts& parts);

  // R: the variances of (v, omega) (B, 2) in K units, from the feature (B, F) (or constant):
  // (a + b)^2 + noise_floor, a = a linear layer of the feature (small initial weights), b learned.
  torch::Tensor observation_variances(const torch::Tensor& feature);
  // Q: the variances of the 5 state dimensions (B, 5) in K units from the normalised (v, omega) (B, 2).
  torch::Tensor process_variances(const torch::Tensor& normalized_velocities);
  // The learned correction of the unicycle (zero without learned_process): [v, omega, cos theta, sin theta]
  // of the state (B, 5) in filter units, v and omega normalised -> (B, 5) in K units per step.
  torch::Tensor process_correction(const torch::Tensor& features_4);
  // The particle filter's log-likelihood of predicted normalised (v, omega) (B, N, 2) given the feature (B, F):
  // (B, N), floored at -20 and non-finite values set to -30.
  torch::Tensor log_likelihood(const torch::Tensor& feature, const torch::Tensor& normalized_velocities);
  // Sets the constant parts b of Q and R so that their variances start at q_std^2 (5 values) and r_std^2
  // (2 values), K units (floored at noise_floor); the heteroscedastic parts keep their weights.
  void start_noise_at(const std::vector<double>& q_std, const std::vector<double>& r_std);
  // The noise models' current values, named for a metrics row: r_std_v, r_std_omega and q_std_x, q_std_y,
  // q_std_theta, q_std_v, q_std_omega (the constant parts' std sqrt(b^2 + noise_floor), K units), and the
  // largest |weight| of each learned network (r_weight_max, q_weight_max, residual_weight_max) that exists.
  std::vector<std::pair<std::string, double>> monitored_values() const;

  bool heteroscedastic_r = true, heteroscedastic_q = true, learned_process = false;
  double noise_floor = 1e-3;
  torch::nn::Linear observation_noise{nullptr};
  torch::Tensor observation_bias, process_bias;
  torch::nn::Sequential process_noise{nullptr}, process_residual{nullptr}, likelihood{nullptr};
  torch::nn::LSTMCell lstm_cell{nullptr};
  torch::nn::Sequential decoder{nullptr};
  torch::Tensor covariance_bias;
};
TORCH_MODULE(KittiBaselineHeads);

}  // namespace dnd::models
