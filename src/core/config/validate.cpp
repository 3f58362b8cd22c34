// validate(Config): every section's own checks, then the combinations that span sections.
#include <string>
#include <vector>

#include "src/core/check.h"
#include "src/core/config.h"

namespace dnd {

namespace {

// The disk task's combinations of method, ViNT and U-Net (the stages a method trains in are its method
// list's: src/filters/disk_methods.h).
void validate_disk_task(const Config& c) {
  const auto& k = c.disk;
  const auto& u = c.model.unet;
  // Frames t-6, t-4, t-2, t, and the prediction heatmap where it is used.
  const int64_t tokens = k.data.context_frames + 1 + (k.use_prediction ? 1 : 0);
  if (c.model.vint.context_size + 1 != tokens) {
    throw ConfigError("model.vint.context_size",
                      str_cat("must be ", tokens - 1, " = disk.data.context_frames",
                              k.use_prediction ? " + 1 (the frames plus the prediction heatmap)"
                                               : " (the frames only, disk.use_prediction false)"));
  }
  if (c.model.vint.encoding_size % k.baseline.transformer_heads != 0) {
    throw ConfigError(
        "disk.baseline.transformer_heads",
        str_cat(k.baseline.transformer_heads,
                " heads do not divide model.vint.encoding_size = ", c.model.vint.encoding_size));
  }
  const int64_t cond = c.model.vint.encoding_size + (k.condition_on_prior ? 2 : 0);
  if (k.method == DiskMethod::kDnd && u.global_cond_dim != cond) {
    throw ConfigError(
        "model.unet.global_cond_dim",
        str_cat("must equal model.vint.encoding_size", k.condition_on_prior ? " + 2" : "", " = ", cond,
                k.condition_on_prior ? " (ViNT's output and the prior, disk.condition_on_prior)" : ""));
  }
  if (u.input_dim != 2)
    throw ConfigError("model.unet.input_dim", "the disk state is a 2-d position: set it to 2");
}

}  // namespace

void validate(const Config& c) {
  c.runtime.validate();
  c.model.validate();
  c.diffusion.validate();
  c.ema.validate();
  c.optim.validate();
  c.train.validate();
  c.toy.validate();
  c.disk.validate();
  c.kitti.validate();
  // What spans sections.
  const auto& u = c.model.unet;
  const auto& t = c.train;
  // The U-Net halves the length at every level but the last, so the horizon must survive that many halvings.
  if (u.down_dims.size() > 16)
    throw ConfigError("model.unet.down_dims", str_cat(u.down_dims.size(), " levels; at most 16"));
  const int64_t factor = int64_t{1} << (u.down_dims.size() - 1);
  if (c.diffusion.horizon % factor != 0) {
    throw ConfigError("diffusion.horizon",
                      str_cat(c.diffusion.horizon, " is not divisible by ", factor,
                              " = 2^(len(model.unet.down_dims) - 1) for ", u.down_dims.size(),
                              " U-Net levels; use a multiple of ", factor, " or fewer levels"));
  }
  if (t.stage < (c.task == Task::kKitti ? 0 : 1)) {
    throw ConfigError("train.stage", str_cat("must be 1, 2 or 3 (kitti also 0), got ", t.stage));
  }
  if (c.task == Task::kDisk) validate_disk_task(c);
  if (c.task == Task::kKitti && c.kitti.method == KittiMethod::kDnd) {
    const auto& f = c.model.fusion.hidden_dims;
    const int64_t state = c.kitti.prior_present_flag ? 6 : 5;
    const int64_t cond = f.empty() ? c.model.kitti_cnn.feature_dim + state : f.back();
    if (u.global_cond_dim != cond) {
      throw ConfigError("model.unet.global_cond_dim",
                        str_cat("must equal the fusion output width ", cond,
                                f.empty() ? (c.kitti.prior_present_flag
                                                 ? " (model.kitti_cnn.feature_dim + the 5-d state + kitti.prior_present_flag)"
                                                 : " (model.kitti_cnn.feature_dim + the 5-d state)")
                                          : " (the last of model.fusion.hidden_dims)"));
    }
    if (u.input_dim != 2)
      throw ConfigError("model.unet.input_dim", "the KITTI update denoises (v, omega): set it to 2");
  }
}

}  // namespace dnd
