// How the disk task's DnD filter turns a frame, and the prediction heatmap of its prior, into ViNT tokens.
// Every mode gives the same tokens up to float rounding (tests/train/test_disk_filter.cpp,
// tests/filters/test_heatmap_table.cpp):
//   plain      the frame and the heatmap through the encoder in one call (one pass over its weights for both)
//   beside     the heatmap on a SideThread while this thread encodes the frame (where LibTorch runs one
//              intra-op thread: faster at batch 1 on two cores)
//   table      the heatmap's token looked up in a HeatmapTokenTable (src/filters/heatmap_token_table.h); the
//              frame alone is encoded
//   ahead      frames of a recorded sequence encoded on a second thread ahead of the steps that use them
//              (DiskDndFilter::run_pipelined, through `pipeline()` and `frames()`)
// Frames (B, 3, S, S) uint8 RGB; priors (B, 2) pixels; tokens (B, E), E = model.vint.encoding_size.
#pragma once

#include <torch/types.h>

#include <atomic>
#include <cstdint>
#include <memory>

#include "models/disk_model.h"
#include "src/core/config.h"
#include "src/core/side_thread.h"
#include "src/filters/heatmap_token_table.h"

namespace dnd::filters {

class DiskFrameEncoder {
 public:
  // `encode_beside`: the beside mode where LibTorch runs one intra-op thread (else plain).
  DiskFrameEncoder(models::DiskModel model, const Config& config, bool encode_beside);

  struct Tokens {
    torch::Tensor frame;    // (B, E)
    torch::Tensor heatmap;  // (B, E); undefined when no prior was given
  };
  // The tokens of `frame` and, when `prior` is defined, of its heatmap, as the mode says.
  Tokens encode(const torch::Tensor& frame, const torch::Tensor& prior);
  // Frames (M, 3, S, S) uint8 -> (M, E) through the encoder (safe to call from two threads at once).
  torch::Tensor frames(const torch::Tensor& frames);
  // The heatmap token of `prior` (B, 2): from the table where there is one, else through the encoder.
  torch::Tensor heatmap(const torch::Tensor& prior);

  // From now on the heatmap's token comes from `table` (built from this encoder's model and config).
  void use_table(std::shared_ptr<const HeatmapTokenTable> table) { table_ = std::move(table); }
  // The second thread of the ahead mode, started on first use.
  SideThread& pipeline();

  bool beside() const { return side_ != nullptr; }
  // Images passed through the encoder since construction: frames, and prediction heatmaps.
  int64_t frames_encoded() const { return frames_encoded_; }
  int64_t heatmaps_encoded() const { return heatmaps_encoded_; }

 private:
  models::DiskModel model_;
  Config config_;
  torch::Device device_;
  std::unique_ptr<SideThread> side_;      // the beside mode's thread
  std::unique_ptr<SideThread> pipeline_;  // the ahead mode's thread
  std::shared_ptr<const HeatmapTokenTable> table_;
  std::atomic<int64_t> frames_encoded_{0}, heatmaps_encoded_{0};
};

}  // namespace dnd::filters
