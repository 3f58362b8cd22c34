// The optimiser's and the EMA's per-step updates as one pass over each parameter's floats, with LibTorch's
// result to the bit.
//
// torch::optim::AdamW's step is nine tensor ops per parameter (the decoupled weight decay, both moments, the
// bias-corrected denominator, the update), each a pass over memory; at the cpu presets' 3.7 M parameters that
// is about 345 MB of traffic per optimiser step, the fused pass about 105 MB. Each value is rounded where
// LibTorch's ops round it: the scalars are cast to float as its kernels cast them, a product-and-add is one
// FMA where its vectorised kernel uses one (add_ with alpha; addcmul_ where the compiler fused it). Which of
// these holds for the LibTorch in use is found once per process by running both on probe tensors (sizes 1 to
// 1031, three steps) and comparing every bit; where no variant matches, or a tensor is not a contiguous float
// CPU tensor (a CUDA run), LibTorch's own ops run. The trained weights are therefore the same either way.
#pragma once

#include <torch/optim/adamw.h>
#include <torch/types.h>

#include <string>

namespace dnd {

// One step of `optimizer` (decoupled weight decay, bias-corrected moments, without amsgrad; its parameters'
// state created as AdamW creates it), fused where that reproduces LibTorch's step, else optimizer.step().
void adamw_step(torch::optim::AdamW& optimizer);

// average = average * decay + value * (1 - decay), as average.mul_(decay).add_(value, 1 - decay) computes it;
// both tensors of one shape.
void ema_fold(torch::Tensor& average, const torch::Tensor& value, double decay);

// The key of a parameter's state in torch::optim::AdamW::state() (what LibTorch's AdamW uses).
std::string adamw_state_key(const torch::Tensor& parameter);

// Whether adamw_step and ema_fold run fused in this process (the probe's verdict; false off the CPU path).
bool fused_adamw_in_use();
bool fused_ema_in_use();

}  // namespace dnd
