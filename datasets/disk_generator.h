// Generator of the synthetic disk-tracking task (docs/design.md §3) and its on-disk format.
//
// Folder layout written by `generate_disk_split` (format version kDiskFormatVersion):
//   <dir>/<split>/manifest.yaml         generator version, every generator parameter, seed, counts,
//                                        occluded-frame fraction
//   <dir>/<split>/seq_NNNNN/frames.png  all frames of the sequence side by side: RGB, height S,
//                                        width S * frames (frame t is columns [t*S, (t+1)*S))
//   <dir>/<split>/seq_NNNNN/labels.csv  t,x,y,vx,vy,visible,occluded  (one row per frame)
// Coordinates: x is the column, y the row, in pixels, pixel centres at integers. (vx, vy) is the constant
// drift of the target (pixels/frame); `visible` counts target pixels not covered by a distractor;
// `occluded` = visible < occlusion_pixels.
//
// Each sequence is a pure function of (seed, split, index): the same call writes identical bytes.
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "src/core/config.h"

namespace dnd::datasets {

constexpr int64_t kDiskFormatVersion = 1;

// The generator parameters a split's manifest records under `generator:` (name, value), in order; the reader
// checks data against a config with the same table (DiskSequenceReader::check_generated_by).
std::vector<std::pair<std::string, double>> manifest_generator_entries(const DiskGeneratorConfig& config);

struct DiskFrameLabel {
  double x = 0, y = 0, vx = 0, vy = 0;
  int64_t visible = 0;
  bool occluded = false;
};

// One generated sequence in memory: frames as RGB bytes (T, S, S, 3) row-major, plus labels.
struct DiskSequence {
  int64_t image_size = 0;
  std::vector<uint8_t> pixels;  // T * S * S * 3
  std::vector<DiskFrameLabel> labels;
};

// A disk to draw: centre (x, y), radius, colour (bytes). Pixels strictly inside the radius are painted.
struct DrawnDisk {
  double x, y, radius;
  uint8_t r, g, b;
};

// Paints `disks` in order into an S x S RGB frame (black background) and returns the number of pixels of
// disk 0 that no later disk covers. `frame` must hold S*S*3 bytes.
int64_t draw_disks(const std::vector<DrawnDisk>& disks, int64_t image_size, uint8_t* frame);

DiskSequence generate_disk_sequence(const DiskGeneratorConfig& config, uint64_t seed,
                                    const std::string& split, int64_t index);

struct DiskSplitSummary {
  int64_t sequences = 0, frames = 0, occluded_frames = 0;
  int64_t bytes = 0;
  double seconds = 0;
  double occluded_fraction() const { return frames ? static_cast<double>(occluded_frames) / frames : 0.0; }
};

// Writes `count` sequences of `split` into <dir>/<split>/ with `threads` worker threads (0 = all cores).
// An existing split folder is replaced only when `overwrite`; otherwise it is an error naming the folder.
DiskSplitSummary generate_disk_split(const DiskGeneratorConfig& config, uint64_t seed, const std::string& dir,
                                     const std::string& split, int64_t count, int64_t threads,
                                     bool overwrite);

// The splits `which` names ("train", "val", "test" or "all") with the config's sequence counts, each as
// generate_disk_split writes it; "all" skips val where validation_sequences is 0, "val" then is an error.
// Returns each written split's name and summary.
std::vector<std::pair<std::string, DiskSplitSummary>> generate_disk_splits(const DiskGeneratorConfig& config,
                                                                           uint64_t seed,
                                                                           const std::string& dir,
                                                                           const std::string& which,
                                                                           int64_t threads, bool overwrite);

}  // namespace dnd::datasets
