// The disk-tracking task: its generator, its samples, its methods and their baselines.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "src/core/config/choices.h"

namespace dnd {

// Synthetic disk-tracking sequences (docs/design.md §3): a pure-red target drawn first, then distractors
// that occlude it; all disks move by a constant velocity plus Gaussian process noise each frame.
struct DiskGeneratorConfig {
  int64_t train_sequences = 500;
  int64_t test_sequences = 100;
  int64_t validation_sequences = 0;
  int64_t frames = 100;
  int64_t image_size = 128;
  int64_t distractors = 100;
  double radius_min = 3.0;
  double radius_max = 6.0;
  double position_margin = 6.0;
  double velocity_max = 1.0;
  double process_noise = 1.5;
  int64_t occlusion_pixels = 10;
  int64_t max_start_tries = 10000;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("train_sequences", train_sequences, "sequences in the train split");
    v.field("test_sequences", test_sequences, "sequences in the test split");
    v.field("validation_sequences", validation_sequences,
            "sequences in the val split (0 = none); evaluations during training then use it instead of test");
    v.field("frames", frames, "frames per sequence");
    v.field("image_size", image_size, "frame width and height in pixels");
    v.field("distractors", distractors, "distractor disks per sequence");
    v.field("radius_min", radius_min,
            "smallest disk radius (pixels); radii ~ U[radius_min, radius_max) for target and distractors");
    v.field("radius_max", radius_max, "radius bound (exclusive)");
    v.field("position_margin", position_margin,
            "start positions ~ U[margin, image_size - margin] per axis (pixels)");
    v.field("velocity_max", velocity_max,
            "velocities ~ U[-velocity_max, velocity_max] per axis, constant per disk (pixels/frame)");
    v.field("process_noise", process_noise, "position noise std per axis per frame (pixels; the paper: 1.5)");
    v.field("occlusion_pixels", occlusion_pixels,
            "the target is occluded when fewer of its pixels are visible");
    v.field("max_start_tries", max_start_tries,
            "attempts at a target start whose noise-free path stays in the frame");
  }
};

// How disk sequences become samples: frames t - spacing*context_frames .. t, the prediction heatmap, the
// normalisation of images (ImageNet statistics, as the reference) and of positions (pixels / position_scale).
struct DiskDataConfig {
  std::string dir = "data/disks";
  int64_t context_frames = 3;
  int64_t frame_spacing = 2;
  int64_t prefetch_trajectories = 4;
  double heatmap_radius = 3.0;
  double soft_heatmap_edge = 0.5;
  double position_scale = 128.0;
  std::vector<double> image_mean = {0.485, 0.456, 0.406};
  std::vector<double> image_std = {0.229, 0.224, 0.225};

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("dir", dir, "dataset folder: train/, val/ and test/ as `dnd generate-disks` writes them");
    v.field("context_frames", context_frames, "earlier frames per sample (the reference: t-6, t-4, t-2)");
    v.field("frame_spacing", frame_spacing, "frames between context frames");
    v.field("prefetch_trajectories", prefetch_trajectories,
            "trajectories decoded ahead on a background thread");
    v.field("heatmap_radius", heatmap_radius,
            "radius of the prediction heatmap disk: the pixels with d^2 <= r^2 (29 pixels for r = 3)");
    v.field("soft_heatmap_edge", soft_heatmap_edge,
            "edge width of stage 3's differentiable heatmap (pixels)");
    v.field("position_scale", position_scale, "diffusion target = position / position_scale");
    v.field("image_mean", image_mean, "per-channel mean subtracted from images in [0, 1]");
    v.field("image_std", image_std, "per-channel std images are divided by");
  }
};

// The disk task's baselines (docs/design.md §7): every one sees the frames through the preset's ViNT and
// uses the constant-velocity process model.
struct DiskBaselineConfig {
  int64_t lstm_hidden = 128;
  int64_t lstm_layers = 1;
  bool residual = true;
  int64_t transformer_frames = 8;
  int64_t transformer_layers = 2;
  int64_t transformer_heads = 4;
  double kf_initial_std = 1.0;
  double kf_jitter = 1e-4;
  double kf_process_std = 1.0;
  double kf_process_velocity_std = -1;
  double kf_initial_velocity_std = -1;
  double kf_gate = 0;
  bool pkf_fit_visible_only = false;
  bool sensor_head = false;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("lstm_hidden", lstm_hidden, "lstm: hidden width");
    v.field("lstm_layers", lstm_layers, "lstm: stacked LSTM layers");
    v.field("residual", residual,
            "lstm and transformer: the constant velocity enters as x_t = x_{t-1} + v + delta_t (the 'with "
            "dynamics' form); false: the network outputs the position itself");
    v.field("transformer_frames", transformer_frames,
            "transformer: tokens are the features of the last N frames");
    v.field("transformer_layers", transformer_layers,
            "transformer: pre-norm encoder layers of width model.vint.encoding_size");
    v.field("transformer_heads", transformer_heads, "transformer: attention heads");
    v.field("kf_initial_std", kf_initial_std,
            "Kalman filters: P0 = std^2 I in pixels and pixels/frame (1 = P0 = I)");
    v.field("kf_jitter", kf_jitter,
            "Kalman filters: added to the innovation covariance's diagonal (pixels^2)");
    v.field("kf_process_std", kf_process_std,
            "backprop_kf: initial value of the learned process-noise std of the position (pixels; the "
            "generator's disk.generator.process_noise is the true one)");
    v.field("kf_process_velocity_std", kf_process_velocity_std,
            "backprop_kf: initial value of the learned process-noise std of the velocity (pixels/frame; the "
            "generator keeps each velocity constant); < 0 = kf_process_std");
    v.field("kf_initial_velocity_std", kf_initial_velocity_std,
            "Kalman filters: P0's velocity std (pixels/frame; the velocity starts at the sequence's, as every "
            "filter's); < 0 = kf_initial_std");
    v.field("kf_gate", kf_gate,
            "Kalman filters: a measurement whose squared Mahalanobis innovation exceeds this is skipped (the "
            "prior is the posterior; chi^2 with 2 degrees of freedom: 13.8 rejects 0.1 % of consistent ones); "
            "0 = every measurement is used");
    v.field("pkf_fit_visible_only", pkf_fit_visible_only,
            "piecewise_kf: R from the val frames where the target is visible only (false: every frame, the "
            "occlusions' outliers included)");
    v.field("sensor_head", sensor_head,
            "backprop_kf, lstm, transformer: output_layer is the sensor's position head Linear(E, 2), the same as "
            "VinT (w.o. pred)'s (train.init_from_modules [vision_encoder, output_layer] starts it from that "
            "sensor); the Backprop KF's R comes from its noise_head, the LSTM and the Transformer read the "
            "sensor's position beside the feature and the prior and give delta through their sequence_head. "
            "false: a head of their own from scratch (Linear(E, 5) with R for the Backprop KF)");
  }
};

struct DiskConfig {
  DiskGeneratorConfig generator;
  DiskDataConfig data;
  DiskBaselineConfig baseline;
  DiskMethod method = DiskMethod::kDnd;
  bool use_prediction = true;
  std::string stage3_heatmap = "straight_through";
  bool stage2_heatmap_always = false;
  bool condition_on_prior = false;
  double prior_noise_std = 0.0;
  bool eval_prior_from_truth = false;
  bool heatmap_token_table = false;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.section("generator", generator);
    v.section("data", data);
    v.section("baseline", baseline);
    v.choice("method", method,
             "the method: dnd, vint (DnD with a linear head instead of the diffusion update), backprop_kf, "
             "piecewise_kf, lstm, transformer");
    v.field("use_prediction", use_prediction,
            "the prediction heatmap is ViNT's last token (the paper's DnD and VinT); false: the frames only "
            "(DnD (no pred), VinT (w.o. pred), the filter baselines), with model.vint.context_size = "
            "data.context_frames");
    v.choice(
        "stage3_heatmap", stage3_heatmap, {"straight_through", "soft"},
        "stage 3: the sampled prior's heatmap is binary in the forward pass with the soft disk's gradient "
        "(straight_through), or the soft disk in both");
    v.field("condition_on_prior", condition_on_prior,
            "append the prior x_hat_t / data.position_scale to ViNT's output as the update's condition "
            "(model.unet.global_cond_dim = encoding_size + 2; zero in teacher-forcing samples without a "
            "heatmap); false = the paper: the prior enters only as the heatmap");
    v.field(
        "stage2_heatmap_always", stage2_heatmap_always,
        "stage 2: the heatmap of the prior fills the last slot in every sample, as in the filter at test "
        "time (false = the paper: only where the target is occluded at t, else a second copy of frame t)");
    v.field(
        "prior_noise_std", prior_noise_std,
        "stage 2: std (pixels, per axis) of Gaussian noise added to the prior where the target is visible "
        "at t (with stage2_heatmap_always), so the update learns to correct it from the frame; 0 = the "
        "paper");
    v.field("eval_prior_from_truth", eval_prior_from_truth,
            "evaluation: the prior of every frame (its heatmap) is the true position instead of the process "
            "model's x_{t-1} + v, as in the paper's 'DnD (10s with gt)' row (e.g. dnd eval CKPT "
            "disk.eval_prior_from_truth=true); false = the filter");
    v.field("heatmap_token_table", heatmap_token_table,
            "evaluation takes the prediction heatmap's ViNT token from a table of every heatmap, built once per "
            "checkpoint and stored beside it as CHECKPOINT.heatmap_tokens (src/filters/heatmap_token_table.h): "
            "one image encoded per step instead of two; the estimates agree to float rounding");
  }
};

}  // namespace dnd
