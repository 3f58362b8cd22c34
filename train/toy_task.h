// Task "toy": the diffusion update learns the toy conditional distribution of datasets/toy_conditional.h.
// The target x is repeated over the horizon (as the disk task repeats its position); row 0 is the sample.
#pragma once

#include "models/diffusion_update.h"
#include "train/trainer.h"

namespace dnd::train {

// Moments of samples drawn from `update` at one condition, next to the true ones.
struct ConditionalMoments {
  double cond = 0, mean = 0, std = 0, true_mean = 0, true_std = 0;
  double mode_fraction = 0;  // share of samples within 2 mode_std of a true mode
};

// Draws config.toy.eval_samples samples per condition in config.toy.eval_conditions (no gradients).
std::vector<ConditionalMoments> sample_moments(models::DiffusionUpdate& update, const Config& config,
                                               at::Generator& generator);

// The toy task's evaluation of `model` (a DiffusionUpdate, e.g. the EMA copy): sample_moments as rows of
// cond, mean, true_mean, std, true_std, mode_fraction. Its run's final evaluation (FinalEvaluation).
std::vector<MetricRow> toy_moment_rows(torch::nn::Module& model, const Config& config, at::Generator& generator);

class ToyTask : public TrainingTask {
 public:
  // Seeds LibTorch with config.seed before building the model, so initialisation is repeatable.
  explicit ToyTask(const Config& config);

  torch::nn::Module& model() override { return *update_; }
  int64_t batch_size() const override { return config_.train.batch_size; }
  torch::Tensor loss(at::Generator& generator, const BatchShard& shard) override;
  bool trains_data_parallel() const override { return true; }
  std::shared_ptr<torch::nn::Module> make_model_copy() const override;

  models::DiffusionUpdate& update() { return update_; }

 private:
  Config config_;
  torch::Device device_;
  models::DiffusionUpdate update_{nullptr};
};

}  // namespace dnd::train
