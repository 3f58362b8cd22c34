#include "src/core/config/kitti_config.h"

#include <cmath>
#include <utility>

#include "src/core/check.h"

namespace dnd {

void KittiGeneratorConfig::validate() const {
  if (frames.empty()) throw ConfigError("kitti.generator.frames", "needs at least one sequence");
  for (size_t i = 0; i < frames.size(); ++i) {
    if (frames[i] < 3) throw ConfigError(str_cat("kitti.generator.frames[", i, "]"), "must be >= 3");
  }
  if (image_width < 8 || image_height < 8)
    throw ConfigError("kitti.generator.image_width", "image_width and image_height must be >= 8");
  if (!(dt > 0)) throw ConfigError("kitti.generator.dt", "must be > 0");
  if (!(speed_std >= 0) || !(turn_rate_std >= 0) || !(speed_time > 0) || !(turn_rate_time > 0))
    throw ConfigError("kitti.generator.speed_std", "stds must be >= 0 and correlation times > 0");
  if (!(camera_height > 0) || !(horizontal_fov > 0 && horizontal_fov < 3.0))
    throw ConfigError("kitti.generator.horizontal_fov", "needs camera_height > 0 and 0 < fov < 3 rad");
  // A post every post_spacing metres along paths of up to (frames x dt x speed) metres: far below a metre
  // the renderer would place millions of posts.
  if (!(post_spacing == 0 || post_spacing >= 0.5))
    throw ConfigError("kitti.generator.post_spacing", "must be 0 (no posts) or >= 0.5 (m)");
  if (!(texture_scale > 0) || !(post_height > 0) || !(post_width > 0))
    throw ConfigError("kitti.generator.texture_scale",
                      "texture_scale, post_height and post_width must be > 0");
  if (!(pixel_noise_std >= 0 && pixel_noise_std <= 255))
    throw ConfigError("kitti.generator.pixel_noise_std", "must be in [0, 255] (grey levels)");
  if (!(motion_blur_exposure >= 0 && motion_blur_exposure <= dt))
    throw ConfigError("kitti.generator.motion_blur_exposure", "must be in [0, dt] (s)");
  if (motion_blur_samples < 2 || motion_blur_samples > 64)
    throw ConfigError("kitti.generator.motion_blur_samples", "must be in 2..64");
  if (!(flicker_std >= 0 && flicker_std <= 2)) throw ConfigError("kitti.generator.flicker_std", "must be in [0, 2]");
  for (const auto& [key, rate] : {std::pair{"drop_rate", drop_rate}, std::pair{"occluder_rate", occluder_rate},
                                  std::pair{"featureless_rate", featureless_rate}}) {
    if (!(rate >= 0 && rate <= 1)) throw ConfigError(str_cat("kitti.generator.", key), "must be a probability in [0, 1]");
  }
  if (drop_burst_max < 1 || occluder_frames < 1 || featureless_frames < 1)
    throw ConfigError("kitti.generator.drop_burst_max",
                      "drop_burst_max, occluder_frames and featureless_frames must be >= 1 (frames)");
  if (!(occluder_fraction > 0 && occluder_fraction <= 1))
    throw ConfigError("kitti.generator.occluder_fraction", "must be in (0, 1]");
}

void KittiDataConfig::validate() const {
  if (fold < 0 || fold >= (folds == "kitti10" ? 10 : 11))
    throw ConfigError("kitti.data.fold", str_cat("must be in 0..", folds == "kitti10" ? 9 : 10));
  if (image_height < 8 || image_width < 8)
    throw ConfigError("kitti.data.image_height", "image_height and image_width must be >= 8");
  if (!(dt > 0)) throw ConfigError("kitti.data.dt", "must be > 0 (1 = per-frame units)");
  if (train_window < 2 || train_stride < 1)
    throw ConfigError("kitti.data.train_window", "needs train_window >= 2 and train_stride >= 1");
  if (eval_window < 2) throw ConfigError("kitti.data.eval_window", "must be >= 2");
  if (val_sequences < 0 || val_sequences > 8)
    throw ConfigError("kitti.data.val_sequences", "must be in 0..8 (a fold trains on the rest)");
}

void CrossvalConfig::validate() const {
  if (stages.empty() || steps.size() != stages.size() || lr.size() != stages.size()) {
    throw ConfigError("kitti.crossval.steps", "stages, steps and lr need one entry each per stage");
  }
  for (size_t i = 0; i < stages.size(); ++i) {
    if (stages[i] < 0 || stages[i] > 3)
      throw ConfigError(str_cat("kitti.crossval.stages[", i, "]"), "must be 0, 1, 2 or 3");
    if (steps[i] < 1) throw ConfigError(str_cat("kitti.crossval.steps[", i, "]"), "must be >= 1");
    if (!(lr[i] > 0)) throw ConfigError(str_cat("kitti.crossval.lr[", i, "]"), "must be > 0");
  }
  if (parallel < 1) throw ConfigError("kitti.crossval.parallel", "must be >= 1");
  if (run_dir.empty()) throw ConfigError("kitti.crossval.run_dir", "must name a folder");
}

void KittiBaselineConfig::validate() const {
  const auto positive = [](const std::vector<double>& values, size_t size, const char* key) {
    if (values.size() != size) throw ConfigError(key, str_cat("needs ", size, " values"));
    for (const double x : values) {
      if (!(x > 0 && std::isfinite(x))) throw ConfigError(key, "every value must be finite and > 0");
    }
  };
  positive(initial_std, 5, "kitti.baseline.initial_std");
  positive(q_init_std, 5, "kitti.baseline.q_init_std");
  positive(r_init_std, 2, "kitti.baseline.r_init_std");
  positive(lstm_uni_position_scale, 2, "kitti.baseline.lstm_uni_position_scale");
  if (!(noise_floor > 0 && noise_floor < 1)) throw ConfigError("kitti.baseline.noise_floor", "must be in (0, 1)");
  if (samples_train < 2 || samples_test < 2 || samples_test > 100000)
    throw ConfigError("kitti.baseline.samples_train", "samples_train and samples_test must be in 2..100000");
  if (!(resampling_alpha >= 0 && resampling_alpha <= 1))
    throw ConfigError("kitti.baseline.resampling_alpha", "must be in [0, 1]");
  if (!(mixture_std > 0 && std::isfinite(mixture_std))) throw ConfigError("kitti.baseline.mixture_std", "must be > 0");
  if (likelihood_pretrain_steps < 0) throw ConfigError("kitti.baseline.likelihood_pretrain_steps", "must be >= 0");
  if (!(likelihood_pretrain_good_std >= 0 && likelihood_pretrain_bad_std >= 0 && likelihood_pretrain_bad_mean >= 0 &&
        std::isfinite(likelihood_pretrain_good_std + likelihood_pretrain_bad_std + likelihood_pretrain_bad_mean)))
    throw ConfigError("kitti.baseline.likelihood_pretrain_good_std",
                      "likelihood_pretrain_good_std, _bad_mean and _bad_std must be finite and >= 0");
  if (!(ukf_alpha > 0) || !(ukf_alpha * ukf_alpha * (5 + ukf_kappa) > 0) || !std::isfinite(ukf_beta))
    throw ConfigError("kitti.baseline.ukf_alpha", "needs alpha > 0 and alpha^2 (5 + kappa) > 0");
  if (lstm_units < 1 || lstm_uni_units < 1 || lstm_units > 8192 || lstm_uni_units > 8192)
    throw ConfigError("kitti.baseline.lstm_units", "lstm_units and lstm_uni_units must be in 1..8192");
  if (smoother_iterations_train < 1 || smoother_iterations_eval < 1 || smoother_iterations_eval > 100)
    throw ConfigError("kitti.baseline.smoother_iterations_eval", "the smoother's iterations must be in 1..100");
}

void KittiConfig::validate() const {
  generator.validate();
  data.validate();
  crossval.validate();
  baseline.validate();
  if (!(0 <= prior_ground_truth_probability && prior_ground_truth_probability <= 1))
    throw ConfigError("kitti.prior_ground_truth_probability", "must be in [0, 1]");
  if (!(prior_noise_std >= 0)) throw ConfigError("kitti.prior_noise_std", "must be >= 0");
  if (condition_pose_offset.size() != 3) throw ConfigError("kitti.condition_pose_offset", "needs 3 values: x, y (m), theta (deg)");
  for (const double x : condition_pose_offset) {
    if (!std::isfinite(x)) throw ConfigError("kitti.condition_pose_offset", "every value must be finite");
  }
}

}  // namespace dnd
