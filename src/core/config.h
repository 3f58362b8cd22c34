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

// ConditionalUnet1D (diffusion_policy), reference values of the disk task (docs/design.md §2).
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

// ViNT sensor model of the disk task (docs/design.md §4): a per-image encoder shared by all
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

// KITTI sensor CNN (docs/design.md §9, Kloss et al.): 4 convs (ReLU, then LayerNorm over
// channels per pixel), flatten, dropout, FC, FC -> the feature f_t; linear heads give (v, omega).
struct KittiCnnConfig {
  std::vector<int64_t> channels = {16, 16, 16, 16};
  std::vector<int64_t> kernels = {7, 5, 5, 5};
  std::vector<int64_t> strides_h = {1, 1, 1, 2};
  std::vector<int64_t> strides_w = {1, 2, 2, 2};
  std::string padding = "valid";  // valid (Kloss, 16x15x16 features) or same (Yi)
  bool layer_norm = true;
  double layer_norm_eps = 1e-3;
  double dropout = 0.3;
  int64_t hidden_dim = 128;   // FC1 width
  int64_t feature_dim = 128;  // FC2 width = f_t

  template <class V>
  void visit(V& v) {
    v.field("channels", channels, "output channels of the 4 convolutions");
    v.field("kernels", kernels, "kernel sizes of the convolutions");
    v.field("strides_h", strides_h, "vertical strides");
    v.field("strides_w", strides_w, "horizontal strides");
    v.choice("padding", padding, {"valid", "same"}, "convolution padding");
    v.field("layer_norm", layer_norm, "LayerNorm over channels after each convolution");
    v.field("layer_norm_eps", layer_norm_eps, "LayerNorm epsilon");
    v.field("dropout", dropout, "dropout on the flattened features (training only)");
    v.field("hidden_dim", hidden_dim, "width of the first fully connected layer");
    v.field("feature_dim", feature_dim, "width of the feature f_t");
  }
};

// KITTI fusion: c_t = concat(f_t, normalised x_hat_t), optionally through an MLP.
struct FusionConfig {
  std::vector<int64_t> hidden_dims;  // empty = plain concatenation; else Linear+Mish layers, last = output
  template <class V>
  void visit(V& v) {
    v.field("hidden_dims", hidden_dims, "MLP widths after the concatenation; empty = concatenation only");
  }
};

struct ModelConfig {
  UnetConfig unet;
  VintConfig vint;
  KittiCnnConfig kitti_cnn;
  FusionConfig fusion;

  template <class V>
  void visit(V& v) {
    v.section("unet", unet);
    v.section("vint", vint);
    v.section("kitti_cnn", kitti_cnn);
    v.section("fusion", fusion);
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
  int64_t estimate_samples = 1;  // a filter's estimate: the mean of this many samples (1 = the paper)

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
    v.field("estimate_samples", estimate_samples,
            "a filter's estimate per update: the mean of this many reverse-diffusion samples (1 = the paper's "
            "single sample); training, stage 3 included, always draws one");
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
  int64_t stage = 1;  // 1, 2 (teacher forcing, parallel over time), 3 (BPTT); kitti also 0 (sensor)
  std::string init_from;     // checkpoint of the previous stage whose raw weights start this one
  std::string init_from_weights = "raw";       // raw (the reference) or ema weights of init_from
  std::vector<std::string> init_from_modules;  // only these children (e.g. [vision_encoder]); empty = all
  int64_t bptt_window = 8;   // stage 3: filter steps unrolled per window (W)
  int64_t bptt_windows = 4;  // stage 3: windows per trajectory, run as one batch
  bool bptt_trains_encoder = true;  // stage 3: gradients reach the per-image encoder (the paper); false: fixed
  int64_t log_every = 50;    // steps between metric rows
  int64_t checkpoint_every = 500;
  int64_t eval_every = 0;  // steps between evaluations during training (EMA weights); 0 = only at the end
  int64_t eval_max = 8;    // those evaluations use at most this many test trajectories / windows; 0 = all
  std::string run_dir = "runs/default";

  template <class V>
  void visit(V& v) {
    v.field("steps", steps,
            "optimiser steps in total (disk: one trajectory per step); 0 with init_from: no training, only what "
            "the method fits after training (piecewise_kf's noise)");
    v.field("batch_size", batch_size, "samples per optimiser step (toy task)");
    v.field("stage", stage,
            "1 or 2 (teacher forcing), 3 (backpropagation through time); kitti: 0 = sensor pretraining");
    v.field("init_from", init_from,
            "checkpoint whose weights initialise this stage; empty = random init");
    v.choice("init_from_weights", init_from_weights, {"raw", "ema"},
             "which weights of init_from start this run: raw (a stage continues its predecessor, as the "
             "reference) or ema (the weights that predecessor is evaluated with)");
    v.field("init_from_modules", init_from_modules,
            "take only these children of the model from init_from (e.g. [vision_encoder]: a baseline starts "
            "from another method's trained sensor); empty = the whole model, strictly");
    v.field("bptt_window", bptt_window, "disk stage 3: filter steps unrolled per window (kitti: kitti.data.train_window)");
    v.field("bptt_windows", bptt_windows, "stage 3: windows per optimiser step, batched");
    v.field("bptt_trains_encoder", bptt_trains_encoder,
            "stage 3 backpropagates into the per-image encoder as well (the paper): kitti's sensor CNN, the disk "
            "ViNT's obs_encoder and compress_obs_enc; false keeps them as stage 2 left them");
    v.field("log_every", log_every, "steps between metric rows");
    v.field("checkpoint_every", checkpoint_every, "steps between checkpoints (the last step always saves)");
    v.field("eval_every", eval_every,
            "steps between evaluations of the EMA weights during training (eval_progress.csv); 0 = off");
    v.field("eval_max", eval_max,
            "evaluations during training use at most this many test trajectories (disk) or windows (kitti); "
            "0 = all");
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

// Synthetic disk-tracking sequences (docs/design.md §3): a pure-red target drawn first, then distractors
// that occlude it; all disks move by a constant velocity plus Gaussian process noise each frame.
struct DiskGeneratorConfig {
  int64_t train_sequences = 500;
  int64_t test_sequences = 100;
  int64_t validation_sequences = 0;  // split "val" (the paper has none); evaluations during training use it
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
    v.field("validation_sequences", validation_sequences,
            "sequences in the val split (0 = none); evaluations during training then use it instead of test");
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

// The disk task's baselines (docs/design.md §7): every one sees the frames through the preset's ViNT and
// uses the constant-velocity process model.
struct DiskBaselineConfig {
  int64_t lstm_hidden = 128;         // lstm: hidden width
  int64_t lstm_layers = 1;           // lstm: stacked layers
  bool residual = true;              // lstm, transformer: x_t = x_{t-1} + v + delta_t; false: x_t = head
  int64_t transformer_frames = 8;    // transformer: the features of the last N frames are its tokens
  int64_t transformer_layers = 2;    // transformer: pre-norm encoder layers (width model.vint.encoding_size)
  int64_t transformer_heads = 4;     // transformer: attention heads
  double kf_initial_std = 1.0;       // Kalman filters: P0 = kf_initial_std^2 I (pixels, pixels/frame)
  double kf_jitter = 1e-4;           // Kalman filters: added to the innovation covariance's diagonal (px^2)
  double kf_process_std = 1.0;       // backprop_kf: initial learned process-noise std per state (pixels)

  template <class V>
  void visit(V& v) {
    v.field("lstm_hidden", lstm_hidden, "lstm: hidden width");
    v.field("lstm_layers", lstm_layers, "lstm: stacked LSTM layers");
    v.field("residual", residual,
            "lstm and transformer: the constant velocity enters as x_t = x_{t-1} + v + delta_t (the 'with "
            "dynamics' form); false: the network outputs the position itself");
    v.field("transformer_frames", transformer_frames, "transformer: tokens are the features of the last N frames");
    v.field("transformer_layers", transformer_layers, "transformer: pre-norm encoder layers");
    v.field("transformer_heads", transformer_heads, "transformer: attention heads");
    v.field("kf_initial_std", kf_initial_std, "Kalman filters: P0 = std^2 I in pixels and pixels/frame (1 = P0 = I)");
    v.field("kf_jitter", kf_jitter, "Kalman filters: added to the innovation covariance's diagonal (pixels^2)");
    v.field("kf_process_std", kf_process_std, "backprop_kf: initial value of the learned process-noise std (pixels)");
  }
};

struct DiskConfig {
  DiskGeneratorConfig generator;
  DiskDataConfig data;
  DiskBaselineConfig baseline;
  // The method trained and evaluated (src/filters/registry.h): dnd (the paper's filter), vint (DnD with the
  // diffusion update replaced by a linear head), backprop_kf, piecewise_kf, lstm, transformer.
  std::string method = "dnd";
  // The prediction heatmap enters ViNT as its last token (the paper); false: ViNT sees the frames only, as in
  // "DnD (no pred)", "VinT (w.o. pred)" and every filter baseline (model.vint.context_size = context_frames).
  bool use_prediction = true;
  // Stage 3's heatmap of the sampled prior: straight_through (binary forward, soft gradient) or soft.
  std::string stage3_heatmap = "straight_through";
  // Stage 2: the last token is the prior's heatmap only where the target is occluded at t (the paper), or in
  // every sample, as in the filter at test time.
  bool stage2_heatmap_always = false;
  // The update's condition: ViNT's output alone (the paper; the prior enters only as the heatmap), or with
  // the prior x_hat_t / data.position_scale appended (then model.unet.global_cond_dim = encoding_size + 2).
  bool condition_on_prior = false;
  // Stage 2: the teacher-forcing prior of every sample whose target is visible at t is moved by N(0, s^2)
  // pixels per axis, so that the update learns to correct a prior from the frame instead of copying it (at
  // test time the prior is the filter's own, less exact, estimate). 0 = the paper.
  double prior_noise_std = 0.0;
  // Evaluation: every frame's prior (and so its heatmap) is the true position instead of the process model's
  // x_{t-1} + v; the paper's "DnD (10s with gt)" row, which shows what the predicted state costs.
  bool eval_prior_from_truth = false;

  template <class V>
  void visit(V& v) {
    v.section("generator", generator);
    v.section("data", data);
    v.section("baseline", baseline);
    v.choice("method", method, {"dnd", "vint", "backprop_kf", "piecewise_kf", "lstm", "transformer"},
             "the method: dnd, vint (DnD with a linear head instead of the diffusion update), backprop_kf, "
             "piecewise_kf, lstm, transformer");
    v.field("use_prediction", use_prediction,
            "the prediction heatmap is ViNT's last token (the paper's DnD and VinT); false: the frames only "
            "(DnD (no pred), VinT (w.o. pred), the filter baselines), with model.vint.context_size = "
            "data.context_frames");
    v.choice("stage3_heatmap", stage3_heatmap, {"straight_through", "soft"},
             "stage 3: the sampled prior's heatmap is binary in the forward pass with the soft disk's gradient "
             "(straight_through), or the soft disk in both");
    v.field("condition_on_prior", condition_on_prior,
            "append the prior x_hat_t / data.position_scale to ViNT's output as the update's condition "
            "(model.unet.global_cond_dim = encoding_size + 2; zero in teacher-forcing samples without a "
            "heatmap); false = the paper: the prior enters only as the heatmap");
    v.field("stage2_heatmap_always", stage2_heatmap_always,
            "stage 2: the heatmap of the prior fills the last slot in every sample, as in the filter at test "
            "time (false = the paper: only where the target is occluded at t, else a second copy of frame t)");
    v.field("prior_noise_std", prior_noise_std,
            "stage 2: std (pixels, per axis) of Gaussian noise added to the prior where the target is visible "
            "at t (with stage2_heatmap_always), so the update learns to correct it from the frame; 0 = the "
            "paper");
    v.field("eval_prior_from_truth", eval_prior_from_truth,
            "evaluation: the prior of every frame (its heatmap) is the true position instead of the process "
            "model's x_{t-1} + v, as in the paper's 'DnD (10s with gt)' row (e.g. dnd eval CKPT "
            "disk.eval_prior_from_truth=true); false = the filter");
  }
};

// Synthetic sequences in the raw KITTI odometry layout (docs/design.md §12, `dnd generate-kitti`): a
// pinhole stereo camera drives along a car-like path (speed and turn rate are smooth random processes) over
// a textured ground plane with posts beside the path, so that v and omega are visible in the image and the
// difference image. Sequence i gets frames[i] frames; every sequence is deterministic per (seed, i).
struct KittiGeneratorConfig {
  std::vector<int64_t> frames = {454, 205, 466, 205, 205, 276, 205, 205, 407, 205, 205};  // sequences 00..10
  int64_t image_width = 300;  // written PNG size (the reader resizes to kitti.data.image_*)
  int64_t image_height = 100;
  double dt = 0.103;               // seconds between frames (also written to times.txt)
  double speed_mean = 8.0;         // m/s, mean of the speed process
  double speed_std = 2.5;          // m/s, stationary std of the speed process
  double speed_min = 1.0;          // m/s, the speed is clamped below
  double speed_time = 4.0;         // s, correlation time of the speed process
  double turn_rate_std = 0.15;     // rad/s, stationary std of the turn-rate process
  double turn_rate_time = 2.0;     // s, correlation time of the turn-rate process
  double camera_height = 1.65;     // m above the ground (KITTI's camera height)
  double camera_pitch = 0.08;      // rad, looking down
  double horizontal_fov = 1.4;     // rad (KITTI's colour cameras: about 1.4)
  double stereo_baseline = 0.54;   // m, image_3 is this far to the right of image_2
  double texture_scale = 0.8;      // m, finest cell size of the ground texture
  double post_spacing = 6.0;       // m along the path between posts beside it
  double post_offset = 5.0;        // m, mean lateral distance of the posts from the path
  double post_height = 2.5;        // m
  double post_width = 0.4;         // m

  template <class V>
  void visit(V& v) {
    v.field("frames", frames, "frames per generated sequence; sequence i is named %02d");
    v.field("image_width", image_width, "width of the written PNGs (pixels)");
    v.field("image_height", image_height, "height of the written PNGs (pixels)");
    v.field("dt", dt, "seconds between frames");
    v.field("speed_mean", speed_mean, "mean speed (m/s)");
    v.field("speed_std", speed_std, "stationary std of the speed (m/s)");
    v.field("speed_min", speed_min, "lowest speed (m/s)");
    v.field("speed_time", speed_time, "correlation time of the speed (s)");
    v.field("turn_rate_std", turn_rate_std, "stationary std of the turn rate (rad/s)");
    v.field("turn_rate_time", turn_rate_time, "correlation time of the turn rate (s)");
    v.field("camera_height", camera_height, "camera height above the ground (m)");
    v.field("camera_pitch", camera_pitch, "downward pitch of the camera (rad)");
    v.field("horizontal_fov", horizontal_fov, "horizontal field of view (rad)");
    v.field("stereo_baseline", stereo_baseline, "distance of image_3's camera right of image_2's (m)");
    v.field("texture_scale", texture_scale, "finest cell of the ground texture (m)");
    v.field("post_spacing", post_spacing, "distance between posts along the path (m)");
    v.field("post_offset", post_offset, "mean lateral distance of the posts from the path (m)");
    v.field("post_height", post_height, "post height (m)");
    v.field("post_width", post_width, "post width (m)");
  }
};

// How KITTI sequences become trajectories and samples (docs/design.md §8).
// State (x, y, theta, v, omega): m, m, rad, m/s, rad/s.
struct KittiDataConfig {
  std::string dir = "data/kitti";  // raw layout: sequences/NN/image_{2,3}, poses/NN.txt
  std::string layout = "raw";      // or "dpf": NN/image_{2,3}/*_%07d.png, NN_image1.txt, NN_image2.txt
  std::string folds = "kitti10";   // KITTI-10 (00, 02-10; 01 never used) or kitti11 (00-10)
  int64_t fold = 0;                // fold k holds out the k-th sequence of the fold list
  int64_t image_height = 50;
  int64_t image_width = 150;
  std::string interpolation = "area";  // resize filter: area, linear or nearest
  double dt = 0.103;                   // seconds per frame for v and omega (1 = per-frame units)
  bool both_cameras = true;            // image_2 and image_3 as two trajectories
  bool mirror = true;                  // plus their left-right mirrored copies
  int64_t train_window = 10;           // training windows: length and stride
  int64_t train_stride = 5;
  int64_t eval_window = 100;  // disjoint evaluation windows of this many frames
  std::string cache_dir;      // preprocessed sequences cached here (keyed by the settings); empty = off

  template <class V>
  void visit(V& v) {
    v.field("dir", dir, "dataset root");
    v.choice("layout", layout, {"raw", "dpf"}, "raw KITTI odometry layout or the 50x150 DPF layout");
    v.choice("folds", folds, {"kitti10", "kitti11"}, "fold scheme");
    v.field("fold", fold, "held-out fold index");
    v.field("image_height", image_height, "network input height (pixels)");
    v.field("image_width", image_width, "network input width (pixels)");
    v.choice("interpolation", interpolation, {"area", "linear", "nearest"}, "resize filter");
    v.field("dt", dt, "seconds per frame for the velocities");
    v.field("both_cameras", both_cameras, "use image_3 as a second trajectory");
    v.field("mirror", mirror, "add left-right mirrored copies");
    v.field("train_window", train_window, "training window length (frames)");
    v.field("train_stride", train_stride, "stride between training windows (frames)");
    v.field("eval_window", eval_window, "disjoint evaluation window length (frames)");
    v.field("cache_dir", cache_dir, "cache of preprocessed sequences; empty = no cache");
  }
};

// The per-fold stage chain of `dnd crossval`: stage s of stages[i] trains steps[i] steps at lr[i], starting
// from the previous stage's checkpoint, in <run_dir>/fold_K/stage_S. Stage 0 pretrains the sensor CNN's
// velocity heads (the "sensor alone" reference and the CNN DnD starts from).
struct CrossvalConfig {
  std::string run_dir = "runs/kitti";
  std::vector<int64_t> stages = {0, 1, 2};
  std::vector<int64_t> steps = {2000, 2000, 2000};
  std::vector<double> lr = {1e-4, 1e-4, 1e-4};
  int64_t parallel = 1;  // folds trained at once, each in its own process

  template <class V>
  void visit(V& v) {
    v.field("run_dir", run_dir, "cross-validation folder: fold_K/ per fold and the aggregated table");
    v.field("stages", stages, "training stages per fold, in order (0 = sensor pretraining)");
    v.field("steps", steps, "optimiser steps of each stage");
    v.field("lr", lr, "peak learning rate of each stage");
    v.field("parallel", parallel, "folds run at once, one process each");
  }
};

struct KittiConfig {
  KittiGeneratorConfig generator;
  KittiDataConfig data;
  CrossvalConfig crossval;
  double prior_ground_truth_probability = 0.5;  // stage 2: the prior is the ground truth with this p, else 0
  double prior_noise_std = 0.0;  // stage 2: N(0, s^2) added to the normalised ground-truth prior; 0 = the paper
  bool condition_on_pose = true;  // the paper: c_t holds the whole predicted state, pose (x, y, theta) included

  template <class V>
  void visit(V& v) {
    v.section("generator", generator);
    v.section("data", data);
    v.section("crossval", crossval);
    v.field("prior_ground_truth_probability", prior_ground_truth_probability,
            "stage 2: probability that the predicted state is the ground truth (else zero)");
    v.field("prior_noise_std", prior_noise_std,
            "stage 2: std of Gaussian noise added to the normalised ground-truth prior (0 = the paper)");
    v.field("condition_on_pose", condition_on_pose,
            "the update's condition holds the predicted pose (x, y, theta) besides (v, omega), as the paper; "
            "false zeroes the pose there, so the update cannot learn where on the training sequences a speed "
            "occurred");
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
  KittiConfig kitti;

  template <class V>
  void visit(V& v) {
    v.field("name", name, "run name");
    v.choice("task", task, {"toy", "disk", "kitti"}, "what is trained");
    v.field("seed", seed, "the one seed that drives initialisation, data and sampling");
    v.section("runtime", runtime);
    v.section("model", model);
    v.section("diffusion", diffusion);
    v.section("ema", ema);
    v.section("optim", optim);
    v.section("train", train);
    v.section("toy", toy);
    v.section("disk", disk);
    v.section("kitti", kitti);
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
