// The ViNT tokens of every prediction heatmap a disk filter can draw in evaluation, computed once per
// checkpoint and looked up per step (docs/performance.md): the binary heatmap of a prior depends only on the
// prior rounded to the pixel grid, and every centre farther than the radius outside the S x S image draws the
// same empty image. So the centres (x, y) with -floor(r) <= x, y <= S - 1 + floor(r) (side = S + 2 floor(r))
// and the empty image are all the heatmaps there are: side^2 + 1 images, encoded in batches.
//
// The table is exact up to float rounding: a token encoded in a batch of 64 and the same token encoded in
// the filter's batch of two differ only in the order of the encoder's floating-point sums (about 1e-6 of a
// token's scale).
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <optional>
#include <string>

#include "models/disk_model.h"
#include "src/core/config.h"

namespace dnd::filters {

class HeatmapTokenTable {
 public:
  // Encodes every heatmap with `model`'s ViNT image encoder (eval mode, no gradients), `batch` at a time.
  static HeatmapTokenTable build(models::DiskModel& model, const Config& config, int64_t batch = 64);
  // The table stored at `path` if its key matches the model's encoder weights and the heatmap settings;
  // else builds it and writes it to `path` (atomically; an unwritable path only skips the write, with a
  // warning). `rebuilt` (if not null) tells which happened.
  static HeatmapTokenTable load_or_build(models::DiskModel& model, const Config& config, const std::string& path,
                                         bool* rebuilt = nullptr);
  // The table stored at `path` if it can be used with `model` and `config` (checksum, key, layout, shape,
  // finite, a few rows encoded again and compared); else nullopt, with the reason in `problem`.
  static std::optional<HeatmapTokenTable> read_stored(models::DiskModel& model, const Config& config,
                                                      const std::string& path, std::string* problem);
  // The file beside a checkpoint: "<checkpoint>.heatmap_tokens".
  static std::string path_beside(const std::string& checkpoint);
  // What the table depends on: an FNV-1a 64 of the image encoder's weights (obs_encoder.*, compress_obs_enc.*),
  // the image size, the heatmap radius and the image normalisation.
  static uint64_t key(models::DiskModel& model, const Config& config);

  // priors (B, 2) pixels -> the tokens (B, E) of their binary heatmaps, on the priors' device.
  torch::Tensor lookup(const torch::Tensor& priors) const;

  int64_t images() const { return tokens_.size(0); }
  int64_t bytes() const { return tokens_.numel() * static_cast<int64_t>(tokens_.element_size()); }
  double build_seconds() const { return build_seconds_; }

 private:
  torch::Tensor tokens_;  // (side^2 + 1, E): row y' * side + x' for x' = x + offset, y' = y + offset; last: empty
  int64_t offset_ = 0, side_ = 0;
  uint64_t key_ = 0;
  double build_seconds_ = 0;
};

}  // namespace dnd::filters
