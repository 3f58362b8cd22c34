#include "src/core/config/kitti_config.h"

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

void KittiConfig::validate() const {
  generator.validate();
  data.validate();
  crossval.validate();
  if (!(0 <= prior_ground_truth_probability && prior_ground_truth_probability <= 1))
    throw ConfigError("kitti.prior_ground_truth_probability", "must be in [0, 1]");
  if (!(prior_noise_std >= 0)) throw ConfigError("kitti.prior_noise_std", "must be >= 0");
}

}  // namespace dnd
