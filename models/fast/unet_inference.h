// Inference form of a ConditionalUnet1D for one horizon and K diffusion steps: the noise prediction of
// the filter's update step, K calls per filter step, at batch 1 in the online filter.
//
// A snapshot of the U-Net's weights when it is built (rebuild it after the weights change). By default a
// copy without autograd, for the filters. `differentiable` builds it from the parameters themselves instead:
// its forward is then differentiable with respect to the weights and inputs, for training that calls the
// U-Net many times per optimiser step at small batch (stage 3 unrolls K calls per filter step); built once
// per step, it costs one pass of every layer over its unit basis (forward and backward).
// It computes what ConditionalUnet1D::forward computes, up to float rounding (the order of the sums), with
// two changes that matter at small batch, where a forward is dominated by reading weights and per-call
// overhead rather than arithmetic:
//  - every Conv1d / ConvTranspose1d runs on inputs of one known length L, so it is an affine map of the
//    flattened (C, L) input, y = A x + b, with A (C_out * L_out, C_in * L). A is built by applying the
//    layer, without bias, to the unit basis (each entry is then one weight, exactly). At the filter's
//    short horizons A is about as large as the kernel or smaller (at L = 1 only the centre tap sees data),
//    and one matrix-vector product replaces im2col plus a GEMM that BLAS repacks on every call. Layers
//    whose A would be much larger than their kernel (long horizons) run as the layer itself.
//  - the FiLM offset of a residual block, Linear(Mish([e_k, c])), splits into a part of the step k alone
//    (precomputed here for k = 0..K-1) and a part of the condition c (`condition`, once per sample run).
//
// Shapes: x (B, H, D) with H = horizon, D = input_dim; cond (B, global_cond_dim); eps (B, H, D).
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "models/conditional_unet1d.h"
#include "models/fast/cpu_kernels.h"

namespace dnd {
class CoreTeam;
}

namespace dnd::models {

class UnetInference {
 public:
  // Snapshot of `unet` (its device and current weights) for samples of `horizon` rows and steps
  // k = 0..num_steps-1.
  UnetInference(ConditionalUnet1DImpl& unet, int64_t horizon, int64_t num_steps, bool differentiable = false);

  // FiLM offsets for every step, one tensor per residual block in the order of the forward pass:
  // cond (B, global_cond_dim) -> (K, B, W_i, 1) each, W_i = C_out (bias) or 2 C_out (scale, bias).
  using Film = std::vector<torch::Tensor>;
  Film condition(const torch::Tensor& cond) const;
  // The same for one step per sample, steps (B,) int64: entries (1, B, W_i, 1), for forward(x, 0, film)
  // (the diffusion loss draws a step per sample).
  Film condition(const torch::Tensor& cond, const torch::Tensor& steps) const;

  // Predicted noise for x (B, H, D) at step k in [0, K), with film = condition(cond) -> (B, H, D).
  torch::Tensor forward(const torch::Tensor& x, int64_t k, const Film& film) const;

  // From now on a forward at batch 1 on the CPU runs its layers on `team`'s cores (src/core/core_team.h):
  // each rank computes its share of every layer's outputs (whole GroupNorm groups, from its own contiguous
  // copy of the layer's matrix columns) into buffers planned once, and the ranks meet after each layer,
  // about 30 times per call. Every value is computed as the layer-by-layer forward computes it, so the
  // result is the same to the bit (tests/models/test_unet_golden.cpp). Throws unless the snapshot is frozen,
  // on the CPU in float32 and every layer flattened. A snapshot where that holds starts on a team of one
  // rank: the same plan on the calling thread, without a tensor and a dispatch per layer (0.090 against
  // 0.098 ms per call of the disk presets' U-Net). nullptr: the layer-by-layer forward. Two forwards at
  // once on the same snapshot (or its copies) are safe: the one that finds the plan in use goes layer by
  // layer.
  void use_team(std::shared_ptr<CoreTeam> team);

  // From now on every flattened layer's matrix is rounded to float16 (IEEE, to nearest) and used so: a
  // forward at batch 1 on the CPU reads the float16 matrix (half the bytes; affine_columns_float16,
  // models/fast/cpu_kernels.h), one at larger batch its float32 widening, so both compute with the same
  // weights (diffusion.unet_float16_columns). Each weight moves by at most 2^-11 of itself. Throws for a
  // differentiable snapshot.
  void use_float16_columns();

  int64_t horizon() const { return horizon_; }
  int64_t num_steps() const { return num_steps_; }
  bool differentiable() const { return differentiable_; }

  // A conv layer on inputs (B, C_in, L) of one length: the transposed matrix `columns` (C_in * L,
  // C_out * L_out), row j the layer's response to input j, and bias (C_out * L_out), or, where that matrix
  // would be too large, the layer itself. A CPU sample of batch 1 without autograd goes through
  // affine_columns (models/fast/cpu_kernels.h), anything else through LibTorch's product.
  struct FlatConv {
    torch::Tensor columns, bias;
    torch::Tensor columns_float16;  // kHalf, the same matrix, after use_float16_columns (columns its widening)
    std::function<torch::Tensor(const torch::Tensor&)> layer;  // set when columns is not
    int64_t out_channels = 0, out_length = 0;
    torch::Tensor operator()(const torch::Tensor& x) const;  // (B, C_in, L) -> (B, C_out, L_out)
  };
  // GroupNorm's parameters; the Mish that follows it in every Conv1dBlock is applied with it. On the CPU
  // without autograd both run as one pass in place over x (a temporary of the forward), followed by a
  // residual block's FiLM where `film` has offsets (models/fast/cpu_kernels.h); elsewhere as LibTorch's ops.
  struct NormMish {
    int64_t groups = 1;
    double eps = 1e-5;
    torch::Tensor weight, bias;
    bool fuses(const torch::Tensor& x) const;  // whether x takes the fused pass
    torch::Tensor operator()(torch::Tensor x, const FilmOffsets& film = {}) const;
  };
  struct Block {
    FlatConv conv0, conv1;
    NormMish norm0, norm1;
    FlatConv residual;                         // no matrix and no layer: identity
    int64_t film_index = 0, out_channels = 0;  // film_index: this block's entry of Film
    bool film_scale = false;                   // FiLM scale and bias (2 * out_channels offsets) or bias only
    torch::Tensor operator()(const torch::Tensor& x, const Film& film, int64_t k) const;
  };

 private:
  int64_t horizon_, num_steps_, input_dim_, global_cond_dim_;
  bool differentiable_;
  std::vector<std::vector<Block>> down_blocks_, up_blocks_;
  std::vector<FlatConv> downsample_, upsample_;  // downsample_ has one fewer entry than down_blocks_
  std::vector<Block> mid_blocks_;
  FlatConv final_conv0_, final_conv1_;
  NormMish final_norm_;
  // All blocks' FiLM offsets side by side (F = sum of W_i): the step part, bias included, and the matrix of
  // the condition part.
  torch::Tensor condition_part(const torch::Tensor& cond) const;  // (B, F)
  Film split_film(const torch::Tensor& offsets) const;            // (K', B, F) -> per block (K', B, W_i, 1)
  torch::Tensor step_film_;            // (K, F)
  torch::Tensor cond_matrix_;          // (F, global_cond_dim)
  std::vector<int64_t> film_offsets_;  // per block: first column in F
  // use_team's split of every layer over the ranks, and the team.
  struct TeamPlan;
  std::shared_ptr<TeamPlan> team_plan_;
  std::shared_ptr<CoreTeam> team_;
  torch::Tensor team_forward(const torch::Tensor& x, int64_t k, const Film& film) const;
  bool plan_applies() const;  // frozen, float32 on the CPU, every layer flattened
  std::vector<FlatConv*> flat_convs();  // every layer that is or may be flattened
};

}  // namespace dnd::models
