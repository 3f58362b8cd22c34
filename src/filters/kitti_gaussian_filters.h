// dEKF, dUKF and dMCUKF (Kloss et al. 2021) on the KITTI task: a Gaussian belief over (x, y, theta, v,
// omega), the unicycle process model with learned heteroscedastic Q, the sensor's (v, omega) with learned
// heteroscedastic R as the observation through the linear H = [e4; e5]. Each step: predict, then update;
// theta and omega are wrapped after both and in every difference. The covariance update is Joseph's form.
//   dekf    linearises the process with its Jacobian (analytic for the unicycle; the learned correction by
//           central differences), stop-gradient on the Jacobian as Kloss et al.
//   dukf    11 sigma points (kitti.baseline.ukf_alpha, ukf_kappa, ukf_beta), circular means for the angles
//   dmcukf  kitti.baseline.samples_train / samples_test whitened Monte Carlo points, equal weights
// The update step draws its points afresh from the predicted belief (mean, P + Q).
#pragma once

#include <functional>

#include "src/filters/kalman.h"
#include "src/filters/kitti_filter_math.h"
#include "src/filters/kitti_baseline_filter.h"

namespace dnd::filters {

// A map of states (N, 5) -> (N, 5) (the process model), and a rule drawing points of a Gaussian.
using StateMap = std::function<torch::Tensor(const torch::Tensor&)>;
using PointRule = std::function<SigmaPoints(const torch::Tensor& mean, const torch::Tensor& covariance)>;

// The EKF's predict: mean = f(mean), P = F P F^T + Q with F = jacobian(mean) (B, 5, 5), Q (B, 5, 5).
Gaussian ekf_predict(const Gaussian& belief, const StateMap& process, const torch::Tensor& jacobian,
                     const torch::Tensor& process_noise);
// The sigma-point predict: `points` of the belief through f, circular mean, wrapped covariance + Q (B, 5, 5).
Gaussian sigma_point_predict(const SigmaPoints& points, const StateMap& process, const torch::Tensor& process_noise);
// The update with z = (v, omega) (B, 2) and R (B, 2, 2): the EKF's (linear H) or, with a point rule, the
// sigma-point update (predicted observations of the points, their circular mean, S and P_xz from the points).
// The innovation's omega is wrapped; the posterior's covariance is Joseph's form with H.
Gaussian ekf_update(const Gaussian& prior, const torch::Tensor& observation, const torch::Tensor& observation_noise);
Gaussian sigma_point_update(const Gaussian& prior, const torch::Tensor& observation,
                            const torch::Tensor& observation_noise, const PointRule& points);

enum class GaussianFilterKind { kExtended, kUnscented, kMonteCarlo };

class KittiGaussianFilter : public KittiBaselineFilter {
 public:
  KittiGaussianFilter(models::KittiModel model, Config config, GaussianFilterKind kind, at::Generator generator);
  bool has_belief() const override { return true; }  // mean (B, 5), covariance (B, 5, 5)

 protected:
  void begin(const torch::Tensor& initial_state, bool training) override;
  Belief advance(const torch::Tensor& feature) override;

 private:
  torch::Tensor process_jacobian(const torch::Tensor& state);  // (B, 5) -> (B, 5, 5), no gradient
  GaussianFilterKind kind_;
  PointRule points_;
  Gaussian belief_;
};

}  // namespace dnd::filters
