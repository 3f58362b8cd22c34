// Typed configuration. Every number the paper or the reference fixes is a named field here, with the
// reference value as its default; the YAML files in configs/ only state what differs.
//
// Each struct lists its fields once, in `visit`; the YAML reader, the writer (`dnd config show`) and
// the command-line overrides all walk that list, so a field cannot be readable but not printable.
//
// Resolution order for `load_config(FILE, OVERRIDES)`:
//   1. FILE is read; if it has `extends: OTHER.yaml` (relative to FILE's folder), OTHER is resolved first
//      (recursively) and FILE's keys are merged over it: maps merge key by key, everything else replaces.
//   2. Each override `key.path=value` (value in YAML syntax, e.g. `model.unet.down_dims=[32,64]`) is set.
//   3. The tree is parsed into `Config`: unknown keys and wrong types throw ConfigError naming the path.
//   4. `validate` rejects impossible combinations (e.g. a horizon the U-Net cannot halve).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dnd {

// Where tensors live and how many intra-op threads LibTorch uses.
struct RuntimeConfig {
  std::string device = "cpu";  // "cpu", "cuda" or "cuda:N"
  int64_t threads = 0;         // intra-op threads; 0 = all cores

  template <class V>
  void visit(V& v) {
    v.field("device", device, "cpu, cuda or cuda:N");
    v.field("threads", threads, "intra-op threads; 0 = all cores");
  }
};

// ConditionalUnet1D (diffusion_policy), reference values of the disk task (reference_dnd.md section 2.4).
struct UnetConfig {
  int64_t input_dim = 2;          // channels of the diffused sample (state dimension)
  int64_t global_cond_dim = 256;  // width of the condition c_t
  int64_t step_embed_dim = 256;   // diffusion-step embedding width
  std::vector<int64_t> down_dims = {64, 128, 256};
  int64_t kernel_size = 3;
  int64_t n_groups = 8;             // GroupNorm groups
  bool cond_predict_scale = false;  // FiLM scale and bias (true) or bias only (false, reference)

  template <class V>
  void visit(V& v) {
    v.field("input_dim", input_dim, "channels of the diffused sample");
    v.field("global_cond_dim", global_cond_dim, "width of the condition vector");
    v.field("step_embed_dim", step_embed_dim, "sinusoidal diffusion-step embedding width");
    v.field("down_dims", down_dims, "channels per U-Net level");
    v.field("kernel_size", kernel_size, "Conv1d kernel size (odd)");
    v.field("n_groups", n_groups, "GroupNorm groups; must divide every level's channels");
    v.field("cond_predict_scale", cond_predict_scale, "FiLM with scale and bias instead of bias only");
  }
};

struct ModelConfig {
  UnetConfig unet;

  template <class V>
  void visit(V& v) {
    v.section("unet", unet);
  }
};

// DDPM noise schedule and sampling (diffusers 0.11 DDPMScheduler as configured by the reference).
struct DiffusionConfig {
  int64_t num_steps = 10;                           // K: training timesteps = sampling steps
  std::string beta_schedule = "squaredcos_cap_v2";  // or "linear"
  double beta_start = 1e-4;                         // linear schedule only
  double beta_end = 0.02;                           // linear schedule only
  double max_beta = 0.999;                          // cap of the cosine schedule
  bool clip_sample = true;                          // clip the predicted x0 to [-clip_range, clip_range]
  double clip_range = 1.0;
  int64_t horizon = 4;  // rows of the diffused sample (identical copies for the disk task)

  template <class V>
  void visit(V& v) {
    v.field("num_steps", num_steps, "K, the number of diffusion steps (training and sampling)");
    v.choice("beta_schedule", beta_schedule, {"squaredcos_cap_v2", "linear"}, "noise schedule");
    v.field("beta_start", beta_start, "first beta of the linear schedule");
    v.field("beta_end", beta_end, "last beta of the linear schedule");
    v.field("max_beta", max_beta, "cap on beta for the cosine schedule");
    v.field("clip_sample", clip_sample, "clip the predicted x0 in each reverse step");
    v.field("clip_range", clip_range, "clip x0 to [-clip_range, clip_range]");
    v.field("horizon", horizon, "rows of the diffused sample; divisible by 2^(len(down_dims)-1)");
  }
};

// Exponential moving average of the weights (diffusers 0.11 EMAModel as used by the reference).
struct EmaConfig {
  double power = 0.75;
  double max_decay = 0.9999;
  double min_decay = 0.0;
  double inv_gamma = 1.0;
  int64_t update_after_step = 0;

  template <class V>
  void visit(V& v) {
    v.field("power", power, "decay(n) = 1 - (1 + n/inv_gamma)^-power");
    v.field("max_decay", max_decay, "upper bound of the decay");
    v.field("min_decay", min_decay, "lower bound of the decay");
    v.field("inv_gamma", inv_gamma, "inverse multiplicative factor of the warm-up");
    v.field("update_after_step", update_after_step, "decay is 0 until this many optimiser steps");
  }
};

// AdamW and the per-step learning-rate schedule (linear warm-up, then cosine to zero).
struct OptimConfig {
  double lr = 1e-4;
  double weight_decay = 0.01;
  double beta1 = 0.9;
  double beta2 = 0.999;
  double eps = 1e-8;
  int64_t warmup_steps = 0;
  double grad_clip_norm = 0.0;  // 0 = no clipping (reference)

  template <class V>
  void visit(V& v) {
    v.field("lr", lr, "peak learning rate");
    v.field("weight_decay", weight_decay, "AdamW decoupled weight decay");
    v.field("beta1", beta1, "AdamW beta1");
    v.field("beta2", beta2, "AdamW beta2");
    v.field("eps", eps, "AdamW epsilon");
    v.field("warmup_steps", warmup_steps, "optimiser steps of linear warm-up before the cosine decay");
    v.field("grad_clip_norm", grad_clip_norm, "clip the global gradient norm to this; 0 = off");
  }
};

struct TrainConfig {
  int64_t steps = 1000;  // optimiser steps in total
  int64_t batch_size = 256;
  int64_t log_every = 50;  // steps between metric rows
  int64_t checkpoint_every = 500;
  std::string run_dir = "runs/default";

  template <class V>
  void visit(V& v) {
    v.field("steps", steps, "optimiser steps in total");
    v.field("batch_size", batch_size, "samples per optimiser step");
    v.field("log_every", log_every, "steps between metric rows");
    v.field("checkpoint_every", checkpoint_every, "steps between checkpoints (the last step always saves)");
    v.field("run_dir", run_dir, "run folder: resolved config, metrics, checkpoints");
  }
};

// Toy conditional distribution used to check that the diffusion update learns: c ~ U[cond_low, cond_high] and
// x | c an equal mixture of N(mean(c) - mode_offset, mode_std^2) and N(mean(c) + mode_offset, mode_std^2),
// mean(c) = mean_offset + mean_slope * c (mode_offset 0 gives a single Gaussian).
struct ToyConfig {
  double mean_offset = 0.0;
  double mean_slope = 0.4;
  double mode_offset = 0.4;
  double mode_std = 0.08;
  double cond_low = -1.0;
  double cond_high = 1.0;
  std::vector<double> eval_conditions = {-0.8, 0.0, 0.8};
  int64_t eval_samples = 2000;

  template <class V>
  void visit(V& v) {
    v.field("mean_offset", mean_offset, "mean of x at c = 0");
    v.field("mean_slope", mean_slope, "d mean / d c");
    v.field("mode_offset", mode_offset, "distance of each mode from the mean; 0 = one Gaussian");
    v.field("mode_std", mode_std, "std of each mode");
    v.field("cond_low", cond_low, "lowest condition value");
    v.field("cond_high", cond_high, "highest condition value");
    v.field("eval_conditions", eval_conditions, "conditions at which samples are compared with the truth");
    v.field("eval_samples", eval_samples, "samples drawn per evaluation condition");
  }
};

struct Config {
  std::string name = "default";
  std::string task = "toy";
  uint64_t seed = 0;
  RuntimeConfig runtime;
  ModelConfig model;
  DiffusionConfig diffusion;
  EmaConfig ema;
  OptimConfig optim;
  TrainConfig train;
  ToyConfig toy;

  template <class V>
  void visit(V& v) {
    v.field("name", name, "run name");
    v.choice("task", task, {"toy"}, "what is trained");
    v.field("seed", seed, "the one seed that drives initialisation, data and sampling");
    v.section("runtime", runtime);
    v.section("model", model);
    v.section("diffusion", diffusion);
    v.section("ema", ema);
    v.section("optim", optim);
    v.section("train", train);
    v.section("toy", toy);
  }
};

// Resolves FILE (with `extends`) and OVERRIDES, parses and validates. Throws ConfigError.
Config load_config(const std::string& path, const std::vector<std::string>& overrides = {});

// The same from YAML text; `origin` names the text in errors, `base_dir` resolves `extends`.
Config parse_config(const std::string& yaml_text, const std::string& origin,
                    const std::vector<std::string>& overrides = {}, const std::string& base_dir = ".");

// Throws ConfigError naming the first impossible combination.
void validate(const Config& config);

// The resolved config as YAML (with one comment per field when `with_docs`); parse_config(to_yaml(c))
// gives back c.
std::string to_yaml(const Config& config, bool with_docs = false);

}  // namespace dnd
