// The one training lifecycle (diffusion_policy style): seed, build, resume from the run folder's latest
// checkpoint if there is one, AdamW with a per-step warm-up + cosine learning rate, optional gradient
// clipping, EMA after every optimiser step, metrics rows, progress, periodic and final checkpoints, and an
// evaluation with the EMA weights at the end. What is trained and on what comes from a TrainingTask.
//
// Data-parallel (WORLD_SIZE > 1 in the environment, src/core/distributed.h): every rank computes its shard of
// each step's global batch (BatchShard), the gradients are averaged over the ranks before clipping (so the
// clipping sees the global gradient norm), and every rank takes the same optimiser and EMA step. Rank 0 alone
// writes the run folder; every rank resumes from its checkpoint. N ranks of a task's batch b equal one process
// of batch N·b up to float summation order, except for draws no global batch defines (BatchShard::own, and
// LibTorch's global generator, e.g. dropout, seeded per rank and step from config.seed).
//
// Run folder (config.train.run_dir):
//   config.yaml          the resolved config
//   metrics.csv/.jsonl   step, loss (mean since the previous row), lr, grad_norm, samples_per_s, then the
//                        task's monitored_values()
//   checkpoints/latest.pt  (see src/core/checkpoint.h)
//   eval.csv/.jsonl      the task's evaluation rows (final, EMA weights)
//   eval_progress.csv/.jsonl  step and the rows of the evaluation during training (every train.eval_every)
#pragma once

#include <ATen/core/Generator.h>
#include <torch/nn/module.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "src/core/batch_shard.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"

namespace dnd::train {

using MetricRow = std::vector<std::pair<std::string, double>>;

class TrainingTask {
 public:
  virtual ~TrainingTask() = default;
  // The module whose parameters are optimised (and averaged by the EMA).
  virtual torch::nn::Module& model() = 0;
  // Samples per optimiser step (for the rate display).
  virtual int64_t batch_size() const = 0;
  // Called once before the first step of a run (0, or the step a resumed run continues from), so a task that
  // streams data can position itself.
  virtual void start_at(int64_t /*step*/) {}
  // Draws one batch with `generator` and returns the scalar loss of `model()` on this rank's shard of it
  // (the whole batch in one process).
  virtual torch::Tensor loss(at::Generator& generator, const BatchShard& shard) = 0;
  // Whether loss() computes a shard of a global batch as BatchShard says (data-parallel training).
  virtual bool trains_data_parallel() const { return false; }
  // A freshly built module of the same architecture (receives the EMA weights for evaluation).
  virtual std::shared_ptr<torch::nn::Module> make_model_copy() const = 0;
  // Sets, once before the first step of a fresh run (after train.init_from), what starts from the training data
  // rather than the config (the KITTI baselines' noise models with kitti.baseline.noise_init_from_residuals);
  // returns whether it changed the weights.
  virtual bool fit_before_training() { return false; }
  // Fits, once the last step is done, what gradients do not train (the Piecewise KF's noise covariances)
  // for `model` (the EMA copy, in eval mode); stored in the last checkpoint's `extra`.
  virtual TensorMap fit_after_training(torch::nn::Module& /*model*/) { return {}; }
  // Values of the model that each metrics row reports after its step, beside the loss (the same names in every
  // row; the KITTI baselines' noise models), so that a run shows whether its learned parts move.
  virtual MetricRow monitored_values() { return {}; }
};

struct TrainOutcome {
  int64_t steps_done = 0;             // optimiser steps done in total (across resumes)
  bool finished = false;              // reached config.train.steps
  double last_loss = 0.0;             // mean loss of the last logged interval
  std::string checkpoint_path;        // latest checkpoint
  std::vector<MetricRow> evaluation;  // empty unless finished (and on ranks other than 0)
  int64_t rank = 0;                   // of a data-parallel group; 0 in one process
};

// The evaluation during training: called every config.train.eval_every steps with a fresh copy of the model
// holding the EMA weights, in eval mode. It must leave the training untouched (it runs on the copy, and the
// global generator's state is restored after it), so that a resumed run stays bit-for-bit.
using PeriodicEvaluation = std::function<std::vector<MetricRow>(torch::nn::Module& ema_model)>;

// The evaluation when training ends: a fresh copy of the model with the EMA weights, in eval mode, and a
// generator seeded from config.seed; its rows go to eval.csv/.jsonl and TrainOutcome::evaluation (the toy
// task's moments; the disk and KITTI tasks are evaluated from their checkpoints, eval/).
using FinalEvaluation = std::function<std::vector<MetricRow>(torch::nn::Module& ema_model, at::Generator& generator)>;

// Trains `task` as `config` says. Resumes from <run_dir>/checkpoints/latest.pt when present. Stops after
// `max_steps_this_call` optimiser steps (0 = until config.train.steps), saving a checkpoint first, so that a
// later call continues exactly where this one stopped. `quiet` suppresses the progress display. `periodic`
// (when set and train.eval_every > 0) is the evaluation during training; its rows go to eval_progress.*;
// `final_evaluation` (when set) the one when training ends.
TrainOutcome run_training(const Config& config, TrainingTask& task, int64_t max_steps_this_call = 0,
                          bool quiet = false, const PeriodicEvaluation& periodic = {},
                          const FinalEvaluation& final_evaluation = {});

// The path of the latest checkpoint in a run folder.
std::string latest_checkpoint_path(const std::string& run_dir);

}  // namespace dnd::train
