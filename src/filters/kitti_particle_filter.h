// dPF-M-lrn (Kloss et al. 2021) on the KITTI task: kitti.baseline.samples_train particles in training and
// samples_test at evaluation, each step
//   1. soft resampling (kitti.baseline.resampling_alpha; src/filters/kitti_filter_math.h), every step;
//   2. every particle through the process model (the unicycle with kitti.baseline.learned_process) plus
//      N(0, Q) noise, Q heteroscedastic per particle, wrapped;
//   3. the learned likelihood of the particle's (v, omega) given the sensor feature added to its log weight;
//   4. the Gaussian summary: weighted circular mean and weighted covariance.
// The particles start at the truth with v and omega spread by kitti.baseline.initial_std (the pose exact).
// Training uses the mixture-likelihood loss (kitti_filter_math.h mixture_nll_k_units) for its NLL.
#pragma once

#include "src/filters/kitti_filter_math.h"
#include "src/filters/kitti_baseline_filter.h"

namespace dnd::filters {

class KittiParticleFilter : public KittiBaselineFilter {
 public:
  KittiParticleFilter(models::KittiModel model, Config config, at::Generator generator);
  bool has_belief() const override { return true; }  // covariance (B, 5, 5), particles (B, N, 5), log weights

 protected:
  void begin(const torch::Tensor& initial_state, bool training) override;
  Belief advance(const torch::Tensor& feature) override;

 private:
  ParticleSet set_;
};

}  // namespace dnd::filters
