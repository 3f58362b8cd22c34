// The DnD filter of the disk task, and the ablations of the paper's disk table that keep its recursion:
//   disk.method dnd, use_prediction true    DnD (ts1, ts2, 5s, 10s; "with gt" through run_with_priors)
//   disk.method dnd, use_prediction false   DnD (no pred): ViNT sees the 4 frames only
//   disk.method vint                        VinT / VinT (w.o. pred): a linear head instead of the diffusion update
//
// State: the target position (x, y) in pixels. Each step t >= t0 (t0 = disk.data.context_frames *
// frame_spacing, the reference's t = 6):
//   x_hat_t = x_{t-1} + v                         ConstantVelocity, v the sequence's velocity (given)
//   c_t     = ViNT(frames t-6, t-4, t-2, t [, heatmap of x_hat_t])   (with disk.condition_on_prior,
//             x_hat_t / position_scale is appended)
//   x_t     = K reverse-diffusion steps of the U-Net conditioned on c_t (dnd), row 0 times position_scale;
//             or output_layer(c_t) times position_scale (vint)
#pragma once

#include <ATen/core/Generator.h>

#include <memory>

#include "models/disk_model.h"
#include "models/fast/unet_inference.h"
#include "src/core/config.h"
#include "src/core/core_team.h"
#include "src/filters/disk_frame_encoder.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/filter.h"
#include "src/filters/heatmap_token_table.h"

namespace dnd::filters {

// ViNT's output for one sample from its tokens (B, N, E) (the heatmap's last where used) and the prior
// (B, 2) pixels: the condition c_t (B, C) of the update (the head's input for vint).
torch::Tensor disk_condition(models::DiskModel& model, const Config& config, const torch::Tensor& tokens,
                             const torch::Tensor& prior);

// The update from a condition (B, C) -> estimate (B, 2) pixels: the reverse diffusion or the linear head.
// `unet` is the U-Net's form: nullptr = the module (one reparameterised sample), a frozen snapshot = the
// filter's estimate (diffusion.estimate_samples), a differentiable snapshot = one reparameterised sample.
torch::Tensor disk_update(models::DiskModel& model, const Config& config, const torch::Tensor& condition,
                          at::Generator& generator, const models::UnetInference* unet);

// One differentiable filter update from the tokens of the context frames (B, C+1, E) and the prior (B, 2)
// pixels, the heatmap drawn as `heatmap` says (stage 3): estimate (B, 2) pixels. `unet` as in disk_update
// (stage 3 passes a differentiable snapshot, built once per optimiser step).
torch::Tensor dnd_disk_update(models::DiskModel& model, const Config& config, const torch::Tensor& frame_tokens,
                              const torch::Tensor& prior, HeatmapKind heatmap, at::Generator& generator,
                              const models::UnetInference* unet = nullptr);

class DiskDndFilter : public Filter, public DiskRollout {
 public:
  // `model` is used in eval mode under NoGradGuard; `generator` draws the sampling noise. The U-Net runs as
  // a UnetInference snapshot taken at every reset: the weights must not change during a sequence.
  // `encode_beside` selects the encoder's beside mode (src/filters/disk_frame_encoder.h).
  DiskDndFilter(models::DiskModel model, Config config, at::Generator generator, bool encode_beside = false);

  std::string name() const override { return name_of(config_.disk.method); }
  int64_t first_time() const override;
  // With diffusion.belief_samples N > 0 (dnd), every belief from t0 on carries N particles (B, N, 2) pixels:
  // reverse-diffusion samples from the step's condition with noise of their own, so the estimate (and the
  // recursion) is the same as without them.
  bool has_belief() const override;
  // initial_state (B, 4): [x, y, vx, vy] at t0 (pixels, pixels/frame); clears the frame tokens.
  void reset(const torch::Tensor& initial_state) override;
  // frame (B, 3, S, S) uint8 RGB -> mean (B, 2) pixels: the estimate for t >= t0, the initial position
  // before. The method's step: encode the frame (and the prior's heatmap), fuse the tokens of the context
  // window with the heatmap's, K reverse-diffusion steps (or the linear head), predict the next prior. Each
  // frame is encoded once; its token is reused while it stays in the context window.
  Belief step(const torch::Tensor& frame) override;
  // `run` over a recorded sequence (frames (T, B, 3, S, S) uint8) with its frames encoded ahead on two
  // threads (src/core/jobs_ahead.h): a second thread encodes them in order, up to `frames_per_call` of them
  // in one encoder call (a batch costs less per frame than single frames: one pass over the weights), while
  // this one runs the steps (heatmap token, transformer, K U-Net calls) and encodes the next untaken frame
  // whenever its step's frame is still being encoded there (where LibTorch runs one intra-op thread;
  // otherwise one after the other). The estimates equal `run`'s up to float rounding (the frames are encoded
  // in other batches).
  // EfficientNet-B0 takes 3.0 ms per 128 px image in a batch of eight against 4.2 alone (one thread), and 16
  // gain no more over a sequence (docs/performance.md).
  static constexpr int64_t kFramesPerEncoderCall = 8;
  torch::Tensor run_pipelined(const torch::Tensor& frames, const torch::Tensor& initial_state,
                              int64_t frames_per_call = kFramesPerEncoderCall);
  // As `run`, with the prior of frame t taken from priors[t] (priors (T, B, 2) pixels; rows before t0 are
  // not used) instead of the process model's: the paper's "with gt" ablation passes the true positions.
  torch::Tensor run_with_priors(const torch::Tensor& frames, const torch::Tensor& initial_state,
                                const torch::Tensor& priors);

  // Stage 3: the same recursion over the windows with gradients, each step K reverse-diffusion steps of a
  // differentiable U-Net snapshot (built once per call) with reparameterised noise from `generator`, the
  // sampled prior's heatmap as disk.stage3_heatmap says; the next step is conditioned on the sampled state.
  // Every frame of the trajectory is encoded once.
  torch::Tensor rollout(const DiskWindows& windows, at::Generator& generator) override;

  // From now on the prediction heatmap's token comes from `table` (src/filters/heatmap_token_table.h; built
  // from this filter's model and config) instead of the encoder: one image encoded per step.
  void use_heatmap_table(std::shared_ptr<const HeatmapTokenTable> table) { encoder_.use_table(std::move(table)); }
  // From now on a step at batch 1 shares its work with `team`'s cores where LibTorch runs one intra-op
  // thread: the U-Net's calls (the estimate's, not the belief's samples; models/fast/unet_inference.h,
  // `use_team`: the same values to the bit) and EfficientNet-B0's 1x1 convolutions
  // (pointwise_conv_for_inference: equal to float rounding). For the latency of one step on two cores; not
  // with the beside mode, whose side thread would make three. Takes effect at the next reset; nullptr goes
  // back to one thread.
  void use_core_team(std::shared_ptr<CoreTeam> team) { team_ = std::move(team); }
  models::DiskModel& model() { return model_; }

  // Images passed through the ViNT encoder since construction: frames, and prediction heatmaps.
  int64_t frames_encoded() const { return encoder_.frames_encoded(); }
  int64_t heatmaps_encoded() const { return encoder_.heatmaps_encoded(); }
  bool encodes_beside() const { return encoder_.beside(); }

 private:
  // Step t from the tokens (B, E) of its frame and of the prior's heatmap (undefined: from the encoder).
  Belief advance(const torch::Tensor& frame_tokens, torch::Tensor heat_tokens);

  models::DiskModel model_;
  Config config_;
  at::Generator generator_;
  at::Generator belief_generator_;  // diffusion.belief_samples' noise
  torch::Device device_;
  std::unique_ptr<models::UnetInference> unet_;  // dnd: the U-Net at the weights of the last reset
  std::shared_ptr<CoreTeam> team_;                // the U-Net's cores at batch 1, or nullptr
  DiskFrameEncoder encoder_;
  FrameTokenWindow window_;
  torch::Tensor prior_, velocity_;
  int64_t time_ = 0;
};

}  // namespace dnd::filters
