// `dnd generate-kitti`: synthetic sequences in the raw KITTI odometry layout (docs/design.md §12).
//
// A stereo pinhole camera (image_2, and image_3 stereo_baseline to its right) drives at camera_height over a
// flat ground plane along a car-like path: speed and turn rate are Ornstein-Uhlenbeck processes (stationary
// std and correlation time from the config) integrated at dt. The ground carries a multi-scale value-noise
// texture; posts stand beside the path at post_spacing. Poses are written like KITTI's (left camera in frame
// 0's camera frame: x right, y down, z forward), so the real reader loads them unchanged. Sequence i is
// deterministic per (seed, i), whatever the number of workers.
#pragma once

#include <cstdint>
#include <string>

#include "src/core/config.h"

namespace dnd::datasets {

struct KittiGenerationSummary {
  int64_t sequences = 0;
  int64_t frames = 0;  // over all sequences
  double bytes = 0;    // written
  double seconds = 0;
};

// Writes sequences 00 .. (frames.size() - 1) under `root` (sequences/ and poses/). An existing root with
// sequences is an error unless `overwrite`. workers = 0: all cores.
KittiGenerationSummary generate_kitti(const KittiGeneratorConfig& config, uint64_t seed,
                                      const std::string& root, int64_t workers, bool overwrite);

}  // namespace dnd::datasets
