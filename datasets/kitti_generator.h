// `dnd generate-kitti`: synthetic sequences in the raw KITTI odometry layout (docs/design.md §12).
//
// A stereo pinhole camera (image_2, and image_3 stereo_baseline to its right) drives at camera_height over a
// flat ground plane along a car-like path: speed and turn rate are Ornstein-Uhlenbeck processes (stationary
// std and correlation time from the config) integrated at dt. The ground carries a multi-scale value-noise
// texture; posts stand beside the path at post_spacing. Poses are written like KITTI's (left camera in frame
// 0's camera frame: x right, y down, z forward), so the real reader loads them unchanged. Sequence i is
// deterministic per (seed, i), whatever the number of workers.
// The hard cases of real drives (kitti.generator.pixel_noise_std, motion_blur_exposure, flicker_std, drop_rate,
// occluder_rate, featureless_rate; all off by default) are drawn from a second stream of the same seed, so
// that the path and the scene do not depend on them and with all of them off the bytes are the clean set's.
#pragma once

#include <cstdint>
#include <string>

#include <torch/types.h>

#include "src/core/config.h"

namespace dnd::datasets {

struct KittiGenerationSummary {
  int64_t sequences = 0;
  int64_t frames = 0;  // over all sequences
  double bytes = 0;    // written
  double seconds = 0;
};

// One rendered sequence: images (F, 3, H, W) uint8 of image_2 and image_3, KITTI poses (F, 12) and times
// (F) in s, and what the hard cases did to each written frame: dropped (F) bool (the previous image
// repeated), featureless (F) bool (the ground drawn without texture), occluded_fraction (F) (the share of
// the image width, and area, an occluder covers), gain (F) (the flicker's intensity factor).
struct KittiSequenceImages {
  torch::Tensor image_2, image_3, poses, times;
  torch::Tensor dropped, featureless, occluded_fraction, gain;
};

// Renders sequence `index` (0 .. frames.size() - 1) of the seed's set in memory.
KittiSequenceImages render_kitti_sequence(const KittiGeneratorConfig& config, uint64_t seed, int64_t index);

// Writes sequences 00 .. (frames.size() - 1) under `root` (sequences/ and poses/). An existing root with
// sequences is an error unless `overwrite`. workers = 0: all cores.
KittiGenerationSummary generate_kitti(const KittiGeneratorConfig& config, uint64_t seed,
                                      const std::string& root, int64_t workers, bool overwrite);

}  // namespace dnd::datasets
