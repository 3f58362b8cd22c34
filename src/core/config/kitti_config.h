// The KITTI-10 task: the synthetic generator, the reader and its folds, the cross-validation chain.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "src/core/config/choices.h"

namespace dnd {

// Synthetic sequences in the raw KITTI odometry layout (docs/design.md §12, `dnd generate-kitti`): a
// pinhole stereo camera drives along a car-like path (speed and turn rate are smooth random processes) over
// a textured ground plane with posts beside the path, so that v and omega are visible in the image and the
// difference image. Sequence i gets frames[i] frames; every sequence is deterministic per (seed, i).
struct KittiGeneratorConfig {
  std::vector<int64_t> frames = {454, 205, 466, 205, 205, 276, 205, 205, 407, 205, 205};
  int64_t image_width = 300;
  int64_t image_height = 100;
  double dt = 0.103;
  double speed_mean = 8.0;
  double speed_std = 2.5;
  double speed_min = 1.0;
  double speed_time = 4.0;
  double turn_rate_std = 0.15;
  double turn_rate_time = 2.0;
  double camera_height = 1.65;
  double camera_pitch = 0.08;
  double horizontal_fov = 1.4;
  double stereo_baseline = 0.54;
  double texture_scale = 0.8;
  double post_spacing = 6.0;
  double post_offset = 5.0;
  double post_height = 2.5;
  double post_width = 0.4;
  // The hard cases of real drives, each off by default (every draw from the sequence's own seed, apart from
  // the path and scene draws, so that turning one on leaves the rest of the sequence as it was).
  double pixel_noise_std = 0;
  double motion_blur_exposure = 0;
  int64_t motion_blur_samples = 4;
  double flicker_std = 0;
  double drop_rate = 0;
  int64_t drop_burst_max = 3;
  double occluder_rate = 0;
  int64_t occluder_frames = 5;
  double occluder_fraction = 0.3;
  double featureless_rate = 0;
  int64_t featureless_frames = 20;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("frames", frames, "frames per generated sequence; sequence i is named %02d");
    v.field("image_width", image_width,
            "width of the written PNGs (pixels; the reader resizes to kitti.data.image_*)");
    v.field("image_height", image_height, "height of the written PNGs (pixels)");
    v.field("dt", dt, "seconds between frames (also written to times.txt)");
    v.field("speed_mean", speed_mean, "mean speed (m/s)");
    v.field("speed_std", speed_std, "stationary std of the speed (m/s)");
    v.field("speed_min", speed_min, "lowest speed (m/s)");
    v.field("speed_time", speed_time, "correlation time of the speed (s)");
    v.field("turn_rate_std", turn_rate_std, "stationary std of the turn rate (rad/s)");
    v.field("turn_rate_time", turn_rate_time, "correlation time of the turn rate (s)");
    v.field("camera_height", camera_height, "camera height above the ground (m; KITTI's: 1.65)");
    v.field("camera_pitch", camera_pitch, "downward pitch of the camera (rad)");
    v.field("horizontal_fov", horizontal_fov,
            "horizontal field of view (rad; KITTI's colour cameras: about 1.4)");
    v.field("stereo_baseline", stereo_baseline, "distance of image_3's camera right of image_2's (m)");
    v.field("texture_scale", texture_scale, "finest cell of the ground texture (m)");
    v.field("post_spacing", post_spacing, "distance between posts along the path (m); 0 = no posts");
    v.field("post_offset", post_offset, "mean lateral distance of the posts from the path (m)");
    v.field("post_height", post_height, "post height (m)");
    v.field("post_width", post_width, "post width (m)");
    v.field("pixel_noise_std", pixel_noise_std,
            "sensor noise: Gaussian, per pixel and channel, std in grey levels (0..255) of the written PNG; 0 = off");
    v.field("motion_blur_exposure", motion_blur_exposure,
            "motion blur along the flow: each frame is the mean of motion_blur_samples renders over this "
            "exposure (s, at most dt) ending at the frame's pose; 0 = off");
    v.field("motion_blur_samples", motion_blur_samples, "renders averaged per blurred frame (>= 2)");
    v.field("flicker_std", flicker_std,
            "exposure / gain flicker: every frame's intensities times exp(N(0, std^2)), both cameras alike; 0 = off");
    v.field("drop_rate", drop_rate,
            "dropped frames: per frame, the probability that a burst of 1..drop_burst_max repeated frames "
            "starts (the previous image written again while the car moves on); 0 = off");
    v.field("drop_burst_max", drop_burst_max, "longest burst of dropped frames (frames)");
    v.field("occluder_rate", occluder_rate,
            "transient occluders: per frame, the probability that a near object (a vehicle or pole: a flat-"
            "coloured block of full image height) appears for occluder_frames frames; 0 = off");
    v.field("occluder_frames", occluder_frames, "frames an occluder stays in view");
    v.field("occluder_fraction", occluder_fraction, "fraction of the image width (and so of its area) an occluder covers");
    v.field("featureless_rate", featureless_rate,
            "texture-poor stretches: per frame, the probability that the ground loses its texture for "
            "featureless_frames frames (a uniform road surface; the posts and the sky stay); 0 = off");
    v.field("featureless_frames", featureless_frames, "frames a texture-poor stretch lasts");
  }
};

// How KITTI sequences become trajectories and samples (docs/design.md §8).
// State (x, y, theta, v, omega): m, m, rad, m/s, rad/s.
struct KittiDataConfig {
  std::string dir = "data/kitti";
  KittiLayout layout = KittiLayout::kRaw;
  std::string folds = "kitti10";
  int64_t fold = 0;
  int64_t image_height = 50;
  int64_t image_width = 150;
  std::string interpolation = "area";
  double dt = 0.103;
  bool both_cameras = true;
  bool mirror = true;
  int64_t train_window = 10;
  int64_t train_stride = 5;
  int64_t eval_window = 100;
  int64_t val_sequences = 1;
  std::string cache_dir;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("dir", dir, "dataset root");
    v.choice("layout", layout,
             "raw (sequences/NN/image_{2,3}, poses/NN.txt) or dpf (the 50x150 layout "
             "NN/image_{2,3}/*_%07d.png, NN_image1.txt)");
    v.choice("folds", folds, {"kitti10", "kitti11"}, "kitti10 (00, 02-10; 01 never used) or kitti11 (00-10)");
    v.field("fold", fold, "the held-out fold: fold k holds out the k-th sequence of the fold list");
    v.field("image_height", image_height, "network input height (pixels)");
    v.field("image_width", image_width, "network input width (pixels)");
    v.choice("interpolation", interpolation, {"area", "linear", "nearest"}, "resize filter");
    v.field("dt", dt, "seconds per frame for v and omega (1 = per-frame units)");
    v.field("both_cameras", both_cameras, "use image_3 as a second trajectory");
    v.field("mirror", mirror, "add left-right mirrored copies");
    v.field("train_window", train_window, "training window length (frames)");
    v.field("train_stride", train_stride, "stride between training windows (frames)");
    v.field("eval_window", eval_window, "disjoint evaluation window length (frames)");
    v.field("val_sequences", val_sequences,
            "training sequences of each fold held out for validation (the ones after the test sequence in the "
            "fold list, cyclically): evaluation during training and every choice use them; 0 = none");
    v.field("cache_dir", cache_dir, "cache of preprocessed sequences, keyed by the settings; empty = off");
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
  int64_t parallel = 1;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("run_dir", run_dir, "cross-validation folder: fold_K/ per fold and the aggregated table");
    v.field("stages", stages, "training stages per fold, in order (0 = sensor pretraining)");
    v.field("steps", steps, "optimiser steps of each stage");
    v.field("lr", lr, "peak learning rate of each stage");
    v.field("parallel", parallel, "folds run at once, one process each");
  }
};

// The differentiable filters and learned baselines of the paper's KITTI table (docs/design.md §16). Units as
// Kloss et al.: "K units" are m, m, deg, m/s, deg/s (their state scaled by 1); the filters run in m, m, rad,
// m/s, rad/s and convert at the noise models and the loss.
struct KittiBaselineConfig {
  std::vector<double> initial_std = {1, 1, 1, 1, 1};
  bool train_initial_noise = true;
  std::vector<double> q_init_std = {1, 1, 1, 1, 1};
  std::vector<double> r_init_std = {1, 1};
  bool noise_init_from_residuals = false;
  bool heteroscedastic_q = true;
  bool heteroscedastic_r = true;
  bool learned_process = false;
  double noise_floor = 1e-3;
  int64_t samples_train = 100;
  int64_t samples_test = 1000;
  double resampling_alpha = 0.05;
  double mixture_std = 5.0;
  int64_t likelihood_pretrain_steps = 0;
  double likelihood_pretrain_good_std = 0.1;
  double likelihood_pretrain_bad_mean = 4.0;
  double likelihood_pretrain_bad_std = 2.0;
  double ukf_alpha = 1.0;
  double ukf_kappa = 0.5;
  double ukf_beta = 0.0;
  FilterLoss loss = FilterLoss::kMixed;
  int64_t lstm_units = 512;
  int64_t lstm_uni_units = 64;
  std::vector<double> lstm_uni_position_scale = {294.42, 316.99};
  SmootherLoss smoother_loss = SmootherLoss::kVel;
  int64_t smoother_iterations_train = 1;
  int64_t smoother_iterations_eval = 5;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("initial_std", initial_std,
            "std of the initial belief per state dimension (K units: m, m, deg, m/s, deg/s; Kloss: 1)");
    v.field("train_initial_noise", train_initial_noise,
            "training windows start from the truth plus N(0, initial_std^2) on v and omega (Kloss: on)");
    v.field("q_init_std", q_init_std, "initial process-noise std per dimension (K units; Kloss: 1)");
    v.field("r_init_std", r_init_std, "initial observation-noise std of (v, omega) (K units; Kloss: 1)");
    v.field("noise_init_from_residuals", noise_init_from_residuals,
            "stage 3 starts Q and R at the RMS of the training residuals instead of q_init_std and r_init_std: "
            "Q per dimension from the unicycle applied to the truth, R from the starting sensor's (v, omega) on "
            "up to 4096 training samples (false: Kloss' constant start)");
    v.field("heteroscedastic_q", heteroscedastic_q, "Q from (v, omega) by an MLP 2-32-32-5 (else a learned constant)");
    v.field("heteroscedastic_r", heteroscedastic_r, "R from the sensor feature by a linear layer (else a learned constant)");
    v.field("learned_process", learned_process,
            "the process model adds an MLP [v, omega, cos theta, sin theta] -> 32-64-64-5 to the unicycle "
            "(its last layer starts at zero)");
    v.field("noise_floor", noise_floor, "constant added to every variance of Q and R (K units^2; Kloss: 1e-3)");
    v.field("samples_train", samples_train, "dMCUKF sigma points and dPF particles in training (Kloss: 100)");
    v.field("samples_test", samples_test, "the same at evaluation (Kloss: 1000)");
    v.field("resampling_alpha", resampling_alpha,
            "dPF soft resampling: sample from (1 - alpha) w + alpha / N, reweight by w / q (Kloss: 0.05)");
    v.field("mixture_std", mixture_std, "dPF mixture-likelihood loss: component std (K units; Kloss: 5)");
    v.field("likelihood_pretrain_steps", likelihood_pretrain_steps,
            "dPF, stage 3: the first N optimiser steps train its learned likelihood alone, on single samples (the "
            "sensor's feature fixed), as Kloss et al. pretrain it: -log max(l(z_good), 1e-6) - log max(1 - "
            "l(z_bad), 1e-6) with l its raw output (which the filter reads as a log-likelihood); 0: none");
    v.field("likelihood_pretrain_good_std", likelihood_pretrain_good_std,
            "the pretraining's z_good: the truth's (v, omega) plus N(0, std^2), in the likelihood's input units "
            "(the training set's z-scores of v and omega; Kloss: 0.1)");
    v.field("likelihood_pretrain_bad_mean", likelihood_pretrain_bad_mean,
            "the pretraining's z_bad: the truth plus or minus N(mean, std^2) per dimension, the same units (Kloss: 4)");
    v.field("likelihood_pretrain_bad_std", likelihood_pretrain_bad_std, "its std (Kloss: 2)");
    v.field("ukf_alpha", ukf_alpha, "dUKF sigma-point spread alpha (Kloss: 1)");
    v.field("ukf_kappa", ukf_kappa, "dUKF kappa (Kloss: 0.5)");
    v.field("ukf_beta", ukf_beta, "dUKF beta (Kloss: 0)");
    v.choice("loss", loss,
             "filter training loss on the states of the window: mixed = (MSE + NLL) / 2 (Kloss' default), "
             "error = MSE, like = NLL (K units; the dPF's NLL is its mixture likelihood)");
    v.field("lstm_units", lstm_units, "LSTM (dy.): units of its LSTM cell (Kloss: 512)");
    v.field("lstm_uni_units", lstm_uni_units, "LSTM (uni.): units of its LSTM (Yi et al.: 64)");
    v.field("lstm_uni_position_scale", lstm_uni_position_scale,
            "LSTM (uni.): metres per unit of its two displacement outputs (Yi et al.: 294.42, 316.99)");
    v.choice("smoother_loss", smoother_loss,
             "E2E smoother: surrogate loss on the velocities (v, omega) or the positions (x, y) (Yi et al.)");
    v.field("smoother_iterations_train", smoother_iterations_train,
            "E2E smoother: Gauss-Newton steps unrolled in training, from the truth (Yi et al.: 1)");
    v.field("smoother_iterations_eval", smoother_iterations_eval,
            "E2E smoother: Gauss-Newton steps at evaluation, from the sensor's dead reckoning");
  }
};

struct KittiConfig {
  KittiGeneratorConfig generator;
  KittiDataConfig data;
  CrossvalConfig crossval;
  KittiBaselineConfig baseline;
  KittiMethod method = KittiMethod::kDnd;
  double prior_ground_truth_probability = 0.5;
  double prior_noise_std = 0.0;
  bool condition_on_pose = true;
  std::vector<double> condition_pose_offset = {0, 0, 0};
  bool prior_present_flag = false;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.section("generator", generator);
    v.section("data", data);
    v.section("crossval", crossval);
    v.choice("method", method,
             "the filter trained: DnD (stages 0-3) or a row of the paper's table, trained by stage 0 (the sensor) "
             "and stage 3 (end to end through the filter over training windows): dEKF, dUKF, dMCUKF, "
             "dPF-M-lrn, LSTM (dy.), LSTM (uni.), the E2E smoother");
    v.section("baseline", baseline);
    v.field("prior_ground_truth_probability", prior_ground_truth_probability,
            "stage 2: probability that the predicted state is the ground truth (else zero)");
    v.field("prior_noise_std", prior_noise_std,
            "stage 2: std of Gaussian noise added to the normalised ground-truth prior (0 = the paper)");
    v.field("condition_on_pose", condition_on_pose,
            "the update's condition holds the predicted pose (x, y, theta) besides (v, omega), as the paper; "
            "false zeroes the pose there, so the update cannot learn where on the training sequences a speed "
            "occurred");
    v.field("prior_present_flag", prior_present_flag,
            "the update's condition gets a sixth state input, 1 where a predicted state is given and 0 for the "
            "zero prior of stage 1 and of stage 2's rows without the truth, so that \"no prior\" differs from a "
            "prior at the training mean; the filter always gives 1 (model.unet.global_cond_dim one larger; "
            "false = the paper)");
    v.field("condition_pose_offset", condition_pose_offset,
            "a diagnostic: (x, y, theta) in m, m, deg added to the predicted pose where it enters the update's "
            "condition (with condition_on_pose), not to the filter's state; a model that reads the motion from "
            "the images is unmoved by it, one that memorised where a speed occurred is not (0 = the paper)");
  }
};

}  // namespace dnd
