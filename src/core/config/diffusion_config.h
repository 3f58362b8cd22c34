// The update step's DDPM schedule and sampling.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dnd {

// DDPM noise schedule and sampling (diffusers 0.11 DDPMScheduler as configured by the reference).
struct DiffusionConfig {
  int64_t num_steps = 10;
  std::string beta_schedule = "squaredcos_cap_v2";
  double beta_start = 1e-4;
  double beta_end = 0.02;
  double max_beta = 0.999;
  bool clip_sample = true;
  double clip_range = 1.0;
  std::string sampler = "ddpm";
  int64_t horizon = 4;
  int64_t estimate_samples = 1;
  int64_t belief_samples = 0;
  int64_t loss_noise_draws = 1;
  bool unet_float16_columns = false;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("num_steps", num_steps, "K, the number of diffusion steps (training and sampling)");
    v.choice("beta_schedule", beta_schedule, {"squaredcos_cap_v2", "linear"},
             "noise schedule: squaredcos_cap_v2 (the reference) or linear");
    v.field("beta_start", beta_start, "first beta of the linear schedule");
    v.field("beta_end", beta_end, "last beta of the linear schedule");
    v.field("max_beta", max_beta, "cap on beta for the cosine schedule");
    v.field("clip_sample", clip_sample, "clip the predicted x0 in each reverse step");
    v.field("clip_range", clip_range, "clip x0 to [-clip_range, clip_range]");
    v.choice("sampler", sampler, {"ddpm", "ddim"},
             "reverse pass: ddpm (the paper: the posterior step with fresh noise at every step) or ddim (DDIM "
             "with eta = 0 on the same K steps: no noise after the starting x_K, so a sample is a function of it)");
    v.field("horizon", horizon,
            "rows of the diffused sample (identical copies of the state, row 0 is the estimate); "
            "divisible by 2^(len(model.unet.down_dims)-1)");
    v.field(
        "estimate_samples", estimate_samples,
        "a filter's estimate per update: the mean of this many reverse-diffusion samples (1 = the paper's "
        "single sample); training, stage 3 included, always draws one");
    v.field("belief_samples", belief_samples,
            "a DnD filter's belief per update: this many more reverse-diffusion samples from the same condition "
            "(their own noise; the estimate is unchanged), scored by their mean and covariance "
            "(eval/belief_scores.h); 0 = none (the paper's filter has no stated belief)");
    v.field("loss_noise_draws", loss_noise_draws,
            "teacher forcing: diffusion steps and noises drawn per sample and condition in the denoising loss "
            "(1 = the paper); more average the encoder's gradient over noise levels at the cost of that many "
            "U-Net passes, while the images are encoded once");
    v.field("unet_float16_columns", unet_float16_columns,
            "a filter's U-Net (the frozen snapshot, models/fast/unet_inference.h) with its weights rounded to "
            "float16 and kept so: half the bytes a batch-1 call reads, the products still summed in float32; the "
            "noise it predicts moves by ~1e-4 of its scale (false = float32 weights, the paper)");
  }
};

}  // namespace dnd
