// The linear-Gaussian Kalman step, differentiable (Backprop KF is trained through it), for any state
// dimension D and observation dimension M, batched over B:
//   predict  mean = A mean,  P = A P A^T + Q
//   update   S = H P H^T + R + jitter I,  K = P H^T S^-1,  mean += K (z - H mean),
//            P = (I - K H) P (I - K H)^T + K R K^T   (Joseph form: symmetric and PSD for any gain)
#pragma once

#include <torch/types.h>

namespace dnd::filters {

struct Gaussian {
  torch::Tensor mean;        // (B, D)
  torch::Tensor covariance;  // (B, D, D)
};

// A (D, D), Q (D, D) or (B, D, D).
Gaussian kalman_predict(const Gaussian& belief, const torch::Tensor& transition, const torch::Tensor& process_noise);

struct KalmanUpdate {
  Gaussian posterior;
  torch::Tensor gain;  // (B, D, M)
};

// The two halves of every Kalman update here (the disk filters' below, and the KITTI EKF's and sigma-point
// updates in kitti_gaussian_filters.h, which form S and the innovation their own way):
// K = P H^T S^-1 through one solve (no explicit inverse): pht = P H^T (B, D, M), S (B, M, M) -> (B, D, M).
torch::Tensor kalman_gain(const torch::Tensor& pht, const torch::Tensor& innovation_covariance);
// Joseph's form (I - K H) P (I - K H)^T + K R K^T: P (B, D, D), K (B, D, M), H (M, D), R (B, M, M).
torch::Tensor joseph_covariance(const torch::Tensor& covariance, const torch::Tensor& gain,
                                const torch::Tensor& observation_matrix, const torch::Tensor& observation_noise);

// z (B, M), R (M, M) or (B, M, M), H (M, D); `jitter` is added to the diagonal of S.
KalmanUpdate kalman_update(const Gaussian& prior, const torch::Tensor& observation,
                           const torch::Tensor& observation_noise, const torch::Tensor& observation_matrix,
                           double jitter = 0.0);

// A covariance from an unconstrained 2-d Cholesky parameterisation: raw (B, 3) = (l0, l1, l2) ->
// L = [[exp l0, 0], [l1, exp l2]] -> R = L L^T (B, 2, 2), positive definite for every finite input.
torch::Tensor cholesky_covariance(const torch::Tensor& raw);

}  // namespace dnd::filters
