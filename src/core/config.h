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

// ViNT sensor model of the disk task (reference_dnd.md section 2.2): a per-image encoder shared by all
// tokens, Linear to encoding_size, sinusoidal position encoding, pre-norm transformer, mean over tokens.
struct VintConfig {
  std::string encoder = "efficientnet-b0";  // or "small-cnn" (the cpu preset)
  int64_t context_size = 4;                 // tokens = context_size + 1 (4 frames + the prediction heatmap)
  int64_t encoding_size = 256;              // token width = width of the condition c_t
  int64_t attention_heads = 4;
  int64_t attention_layers = 4;
  int64_t ff_dim_factor = 4;  // feed-forward width = ff_dim_factor * encoding_size
  double transformer_dropout = 0.1;
  double encoder_dropout = 0.2;    // after pooling the encoder's features (EfficientNet's top dropout)
  double drop_connect_rate = 0.2;  // EfficientNet stochastic depth, scaled by block index / 16
  std::vector<int64_t> small_cnn_channels = {32, 64, 128, 256};  // small-cnn: stride-2 conv stages

  template <class V>
  void visit(V& v) {
    v.choice("encoder", encoder, {"efficientnet-b0", "small-cnn"}, "per-image encoder");
    v.field("context_size", context_size, "tokens = context_size + 1");
    v.field("encoding_size", encoding_size, "token width and condition width");
    v.field("attention_heads", attention_heads, "heads per transformer layer");
    v.field("attention_layers", attention_layers, "transformer layers");
    v.field("ff_dim_factor", ff_dim_factor, "feed-forward width / encoding_size");
    v.field("transformer_dropout", transformer_dropout, "dropout inside the transformer layers");
    v.field("encoder_dropout", encoder_dropout, "dropout on the pooled encoder features");
    v.field("drop_connect_rate", drop_connect_rate, "EfficientNet drop-connect rate (training only)");
    v.field("small_cnn_channels", small_cnn_channels, "channels of the small-cnn encoder's stride-2 stages");
  }
};

struct ModelConfig {
  UnetConfig unet;
  VintConfig vint;

  template <class V>
  void visit(V& v) {
    v.section("unet", unet);
    v.section("vint", vint);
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
  int64_t steps = 1000;      // optimiser steps in total (disk task: one trajectory per step)
  int64_t batch_size = 256;  // samples per step (toy task; the disk task's batch is one trajectory)
  int64_t stage = 1;         // disk task: 1, 2 (teacher forcing, parallel over time), 3 (BPTT)
  std::string init_from;     // checkpoint of the previous stage whose raw weights start this one
  int64_t bptt_window = 8;   // stage 3: filter steps unrolled per window (W)
  int64_t bptt_windows = 4;  // stage 3: windows per trajectory, run as one batch
  int64_t log_every = 50;    // steps between metric rows
  int64_t checkpoint_every = 500;
  std::string run_dir = "runs/default";

  template <class V>
  void visit(V& v) {
    v.field("steps", steps, "optimiser steps in total (disk: one trajectory per step)");
    v.field("batch_size", batch_size, "samples per optimiser step (toy task)");
    v.field("stage", stage, "disk task: 1 or 2 (teacher forcing), 3 (backpropagation through time)");
    v.field("init_from", init_from,
            "checkpoint whose raw weights initialise this stage; empty = random init");
    v.field("bptt_window", bptt_window, "stage 3: filter steps unrolled per window");
    v.field("bptt_windows", bptt_windows, "stage 3: windows per trajectory, batched");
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

// Synthetic disk-tracking sequences (design.md decision 5): a pure-red target drawn first, then distractors
// that occlude it; all disks move by a constant velocity plus Gaussian process noise each frame.
struct DiskGeneratorConfig {
  int64_t train_sequences = 500;
  int64_t test_sequences = 100;
  int64_t frames = 100;      // per sequence
  int64_t image_size = 128;  // square frames, pixels
  int64_t distractors = 100;
  double radius_min = 3.0;  // radius ~ U[radius_min, radius_max), target and distractors
  double radius_max = 6.0;
  double position_margin = 6.0;     // start positions ~ U[margin, image_size - margin] per axis
  double velocity_max = 1.0;        // velocity ~ U[-velocity_max, velocity_max] per axis, constant
  double process_noise = 1.5;       // position noise std per axis per frame (the paper's 1.5 N(0, I))
  int64_t occlusion_pixels = 10;    // occluded when fewer target pixels are visible
  int64_t max_start_tries = 10000;  // resampling of the target start until its noise-free path stays in frame

  template <class V>
  void visit(V& v) {
    v.field("train_sequences", train_sequences, "sequences in the train split");
    v.field("test_sequences", test_sequences, "sequences in the test split");
    v.field("frames", frames, "frames per sequence");
    v.field("image_size", image_size, "frame width and height in pixels");
    v.field("distractors", distractors, "distractor disks per sequence");
    v.field("radius_min", radius_min, "smallest disk radius (pixels)");
    v.field("radius_max", radius_max, "radius bound (exclusive)");
    v.field("position_margin", position_margin, "start positions keep this distance from the border");
    v.field("velocity_max", velocity_max, "velocity bound per axis (pixels/frame)");
    v.field("process_noise", process_noise, "position noise std per axis per frame (pixels)");
    v.field("occlusion_pixels", occlusion_pixels, "the target is occluded with fewer visible pixels");
    v.field("max_start_tries", max_start_tries, "attempts to find a target start that keeps it in frame");
  }
};

// How disk sequences become samples: frames t - spacing*context_frames .. t, the prediction heatmap, the
// normalisation of images (ImageNet statistics, as the reference) and of positions (pixels / position_scale).
struct DiskDataConfig {
  std::string dir = "data/disks";  // holds train/ and test/ as written by `dnd generate-disks`
  int64_t context_frames = 3;      // earlier frames per sample (reference: t-6, t-4, t-2)
  int64_t frame_spacing = 2;
  int64_t prefetch_trajectories = 4;  // decoded trajectories kept ahead of the consumer
  double heatmap_radius = 3.0;        // binary disk: pixels with d^2 <= radius^2 (29 pixels for radius 3)
  double soft_heatmap_edge = 0.5;     // soft disk edge width (pixels) for stage 3
  double position_scale = 128.0;      // diffusion target = position / position_scale
  std::vector<double> image_mean = {0.485, 0.456, 0.406};
  std::vector<double> image_std = {0.229, 0.224, 0.225};

  template <class V>
  void visit(V& v) {
    v.field("dir", dir, "dataset folder (train/ and test/ inside)");
    v.field("context_frames", context_frames, "earlier frames per sample");
    v.field("frame_spacing", frame_spacing, "frames between context frames");
    v.field("prefetch_trajectories", prefetch_trajectories,
            "trajectories decoded ahead on a background thread");
    v.field("heatmap_radius", heatmap_radius, "radius of the prediction heatmap disk (pixels)");
    v.field("soft_heatmap_edge", soft_heatmap_edge, "edge width of the differentiable heatmap (pixels)");
    v.field("position_scale", position_scale, "positions are divided by this for the diffusion target");
    v.field("image_mean", image_mean, "per-channel mean subtracted from images in [0, 1]");
    v.field("image_std", image_std, "per-channel std images are divided by");
  }
};

struct DiskConfig {
  DiskGeneratorConfig generator;
  DiskDataConfig data;

  template <class V>
  void visit(V& v) {
    v.section("generator", generator);
    v.section("data", data);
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
  DiskConfig disk;

  template <class V>
  void visit(V& v) {
    v.field("name", name, "run name");
    v.choice("task", task, {"toy", "disk"}, "what is trained");
    v.field("seed", seed, "the one seed that drives initialisation, data and sampling");
    v.section("runtime", runtime);
    v.section("model", model);
    v.section("diffusion", diffusion);
    v.section("ema", ema);
    v.section("optim", optim);
    v.section("train", train);
    v.section("toy", toy);
    v.section("disk", disk);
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
