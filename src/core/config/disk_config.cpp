#include "src/core/config/disk_config.h"

#include <cmath>

#include "src/core/check.h"

namespace dnd {

void DiskGeneratorConfig::validate() const {
  if (train_sequences < 0 || test_sequences < 0 || validation_sequences < 0)
    throw ConfigError("disk.generator.train_sequences", "sequence counts must be >= 0");
  if (image_size < 8) throw ConfigError("disk.generator.image_size", "must be >= 8");
  if (distractors < 0) throw ConfigError("disk.generator.distractors", "must be >= 0");
  if (!(0 < radius_min && radius_min < radius_max)) {
    throw ConfigError("disk.generator.radius_max", "needs 0 < radius_min < radius_max");
  }
  if (!(0 <= position_margin && 2 * position_margin < static_cast<double>(image_size))) {
    throw ConfigError("disk.generator.position_margin", "must be >= 0 and leave room inside the image");
  }
  if (!(velocity_max >= 0) || !(process_noise >= 0))
    throw ConfigError("disk.generator.process_noise", "velocity_max and process_noise must be >= 0");
  if (occlusion_pixels < 0) throw ConfigError("disk.generator.occlusion_pixels", "must be >= 0");
  if (max_start_tries < 1) throw ConfigError("disk.generator.max_start_tries", "must be >= 1");
}

void DiskDataConfig::validate() const {
  if (dir.empty()) throw ConfigError("disk.data.dir", "must name the dataset folder");
  if (context_frames < 0 || frame_spacing < 1)
    throw ConfigError("disk.data.frame_spacing", "needs context_frames >= 0 and frame_spacing >= 1");
  if (prefetch_trajectories < 1) throw ConfigError("disk.data.prefetch_trajectories", "must be >= 1");
  if (!(heatmap_radius > 0) || !(soft_heatmap_edge > 0))
    throw ConfigError("disk.data.heatmap_radius", "heatmap_radius and soft_heatmap_edge must be > 0");
  if (!(position_scale > 0)) throw ConfigError("disk.data.position_scale", "must be > 0");
  if (image_mean.size() != 3 || image_std.size() != 3) {
    throw ConfigError("disk.data.image_mean", "image_mean and image_std need 3 values (R, G, B)");
  }
  for (const double s : image_std) {
    if (!(s > 0)) throw ConfigError("disk.data.image_std", "every entry must be > 0");
  }
}

void DiskBaselineConfig::validate() const {
  if (lstm_hidden < 1 || lstm_layers < 1)
    throw ConfigError("disk.baseline.lstm_hidden", "lstm_hidden and lstm_layers must be >= 1");
  if (transformer_frames < 1 || transformer_layers < 1)
    throw ConfigError("disk.baseline.transformer_frames",
                      "transformer_frames and transformer_layers must be >= 1");
  if (transformer_heads < 1) throw ConfigError("disk.baseline.transformer_heads", "must be >= 1");
  if (!(kf_gate >= 0) || !std::isfinite(kf_gate))
    throw ConfigError("disk.baseline.kf_gate", "must be >= 0 and finite (0 = no gate)");
  if (std::isnan(kf_process_velocity_std) || kf_process_velocity_std == 0)
    throw ConfigError("disk.baseline.kf_process_velocity_std",
                      "must be > 0 (pixels/frame) or < 0 (= kf_process_std)");
  if (std::isnan(kf_initial_velocity_std) || kf_initial_velocity_std == 0)
    throw ConfigError("disk.baseline.kf_initial_velocity_std", "must be > 0 (pixels/frame) or < 0 (= kf_initial_std)");
  if (!(kf_initial_std > 0) || !(kf_jitter >= 0) || !(kf_process_std > 0))
    throw ConfigError("disk.baseline.kf_initial_std",
                      "kf_initial_std and kf_process_std must be > 0, kf_jitter >= 0");
}

void DiskConfig::validate() const {
  generator.validate();
  data.validate();
  baseline.validate();
  if (generator.frames <= data.context_frames * data.frame_spacing) {
    throw ConfigError("disk.generator.frames",
                      str_cat(generator.frames, " frames leave no sample after the context of ",
                              data.context_frames, " x ", data.frame_spacing, " frames"));
  }
  if (!(prior_noise_std >= 0))
    throw ConfigError("disk.prior_noise_std", "must be >= 0 (pixels per axis; 0 = off)");
  const bool filter_baseline = method != DiskMethod::kDnd && method != DiskMethod::kVint;
  if (filter_baseline && use_prediction) {
    throw ConfigError("disk.use_prediction",
                      str_cat("disk.method ", method, " sees the frames only: set it to false"));
  }
  if (condition_on_prior && (method != DiskMethod::kDnd || !use_prediction))
    throw ConfigError("disk.condition_on_prior", "applies to disk.method dnd with use_prediction only");
}

}  // namespace dnd
