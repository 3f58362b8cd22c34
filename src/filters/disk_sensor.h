// The sensor side shared by every disk filter and its training: the ViNT tokens of frames and of the
// prediction heatmap, the window of tokens a filter keeps so that each frame is encoded once, and ViNT's
// feature of a sample (its context frames, and the heatmap where the method uses the prediction).
//
// Shapes: frames (M, 3, S, S) uint8 RGB; heatmaps (M, 3, S, S) float in [0, 1]; tokens (M, E) with
// E = model.vint.encoding_size; a sample's tokens (B, N, E) with N = model.vint.context_size + 1.
#pragma once

#include <ATen/core/Generator.h>

#include <torch/types.h>

#include <cstdint>
#include <deque>

#include "models/disk_model.h"
#include "src/core/config.h"
#include "src/filters/filter.h"

namespace dnd::filters {

enum class HeatmapKind { kBinary, kSoft, kStraightThrough };

// Stage 3's heatmap as disk.stage3_heatmap says.
HeatmapKind stage3_heatmap_kind(const Config& config);

// The heatmap image of priors (B, 2) pixels: (B, 3, S, S) float (S = disk.generator.image_size).
torch::Tensor prior_heatmap(const Config& config, const torch::Tensor& prior, HeatmapKind kind);

// uint8 frames or float heatmaps (M, 3, S, S) -> tokens (M, E): normalised as disk.data says, then ViNT's
// per-image encoder.
torch::Tensor encode_images(models::DiskModel& model, const Config& config, const torch::Tensor& images);

// Row indices of the context frames of every sample time t0 .. T-1 of a sequence of `length` frames:
// (T - t0, C + 1) int64, oldest first.
torch::Tensor context_index_table(const DiskDataConfig& data, int64_t length);

// ViNT's feature of every sample t = t0 .. T-1 of one sequence from its context frames alone (no heatmap):
// frames (T, 3, S, S) uint8 -> (T - t0, E); each frame encoded once. Differentiable.
torch::Tensor context_features(models::DiskModel& model, const Config& config, const torch::Tensor& frames);

// The tokens of the last t0 + 1 frames of a batch of sequences, oldest first: what a filter keeps.
class FrameTokenWindow {
 public:
  explicit FrameTokenWindow(const DiskDataConfig& data) : data_(data) {}
  void clear() { tokens_.clear(); }
  // The tokens (B, E) of frame t (frames arrive as t = 0, 1, ...).
  void push(torch::Tensor tokens);
  // The tokens of the context frames of the newest frame t >= t0: (B, C + 1, E).
  torch::Tensor context() const;

 private:
  DiskDataConfig data_;
  std::deque<torch::Tensor> tokens_;
  int64_t newest_ = -1;
};

// Windows of one trajectory for a differentiable rollout (stage 3): each of the W windows starts from the
// truth at its first frame and runs `length` steps.
struct DiskWindows {
  torch::Tensor frames;   // (T, 3, S, S) uint8, the whole trajectory, on the model's device
  torch::Tensor starts;   // (W,) int64 on the model's device: each window's first time index, >= t0
  int64_t length = 0;     // steps per window; starts + length <= T
  torch::Tensor initial;  // (W, 4) [x, y, vx, vy] at each window's first frame (pixels, pixels/frame)
};

// A disk filter that trains through time: `rollout` runs its own recursion over the windows with gradients
// (the model in whatever mode the caller set), `generator` drawing the update's noise, and returns the
// estimates (length, W, 2) in pixels, step j of window w at frame starts[w] + j. It is the same recursion as
// `run`'s (tests/train/test_disk_filter.cpp runs one window through both).
class DiskRollout {
 public:
  virtual ~DiskRollout() = default;
  virtual torch::Tensor rollout(const DiskWindows& windows, at::Generator& generator) = 0;
};

// Throws unless initial_state is (B, 4) = [x, y, vx, vy] (`who` names the filter).
void check_disk_initial_state(const std::string& who, const torch::Tensor& initial_state);
// Throws unless frame is (batch, 3, S, S).
void check_disk_frame(const std::string& who, const torch::Tensor& frame, int64_t batch);

// What the disk baselines that see the frames only share: the checks, the frame-token window and the time
// index. A subclass turns ViNT's feature of frame t >= first_time() into a belief; before that, `step`
// returns the initial state's first state_columns() columns.
class DiskFeatureFilter : public Filter, public DiskRollout {
 public:
  DiskFeatureFilter(models::DiskModel model, Config config);
  std::string name() const override { return name_of(config_.disk.method); }
  int64_t first_time() const override;
  void reset(const torch::Tensor& initial_state) final;  // (B, 4) [x, y, vx, vy]
  Belief step(const torch::Tensor& frame) final;          // (B, 3, S, S) uint8
  // start() at the windows' initial states, then update() on each step's feature: columns 0-1 of the means.
  torch::Tensor rollout(const DiskWindows& windows, at::Generator& generator) override;

 protected:
  virtual void start(const torch::Tensor& initial_state) = 0;  // (B, 4) on the model's device
  virtual Belief update(const torch::Tensor& feature) = 0;     // ViNT's feature (B, E) of frame t's context
  // D of the belief's mean: the first D columns of the initial state are the mean before first_time().
  virtual int64_t state_columns() const = 0;

  models::DiskModel model_;
  Config config_;

 private:
  FrameTokenWindow window_;
  torch::Tensor initial_;
  int64_t time_ = 0;
};

}  // namespace dnd::filters
