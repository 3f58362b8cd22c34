#include "models/conditional_unet1d.h"

#include <cmath>

#include "src/core/check.h"

namespace dnd::models {

namespace nn = torch::nn;

SinusoidalStepEmbeddingImpl::SinusoidalStepEmbeddingImpl(int64_t dim_) : dim(dim_) {
  DND_CHECK(dim >= 4 && dim % 2 == 0, "step embedding dim must be even and >= 4, got ", dim);
}

torch::Tensor SinusoidalStepEmbeddingImpl::forward(const torch::Tensor& steps) {
  const int64_t half = dim / 2;
  const double scale = std::log(10000.0) / static_cast<double>(half - 1);
  const auto freqs = torch::exp(torch::arange(half, steps.options().dtype(torch::kFloat32)) * -scale);
  const auto args = steps.to(torch::kFloat32).unsqueeze(1) * freqs.unsqueeze(0);
  return torch::cat({args.sin(), args.cos()}, -1);
}

Conv1dBlockImpl::Conv1dBlockImpl(int64_t in_channels, int64_t out_channels, int64_t kernel_size,
                                 int64_t n_groups) {
  // Built in registration order so that seeded initialisation matches Python's.
  block = nn::Sequential();
  auto conv = nn::Conv1d(nn::Conv1dOptions(in_channels, out_channels, kernel_size).padding(kernel_size / 2));
  block->push_back(conv);
  block->push_back(nn::GroupNorm(nn::GroupNormOptions(n_groups, out_channels)));
  block->push_back(nn::Mish());
  register_module("block", block);
}

torch::Tensor Conv1dBlockImpl::forward(const torch::Tensor& x) {
  return block->forward(x);
}

ConditionalResidualBlock1DImpl::ConditionalResidualBlock1DImpl(int64_t in_channels, int64_t out_channels_,
                                                               int64_t cond_dim, int64_t kernel_size,
                                                               int64_t n_groups, bool cond_predict_scale_)
    : out_channels(out_channels_), cond_predict_scale(cond_predict_scale_) {
  blocks = nn::ModuleList();
  blocks->push_back(Conv1dBlock(in_channels, out_channels, kernel_size, n_groups));
  blocks->push_back(Conv1dBlock(out_channels, out_channels, kernel_size, n_groups));
  register_module("blocks", blocks);
  cond_encoder = nn::Sequential();
  cond_encoder->push_back(nn::Mish());
  cond_encoder->push_back(nn::Linear(cond_dim, cond_predict_scale ? 2 * out_channels : out_channels));
  register_module("cond_encoder", cond_encoder);
  if (in_channels != out_channels) {
    residual_conv =
        register_module("residual_conv", nn::Conv1d(nn::Conv1dOptions(in_channels, out_channels, 1)));
  }
}

torch::Tensor ConditionalResidualBlock1DImpl::forward(const torch::Tensor& x, const torch::Tensor& cond) {
  auto out = blocks[0]->as<Conv1dBlock>()->forward(x);
  const auto embed = cond_encoder->forward(cond).unsqueeze(-1);  // (B, C or 2C, 1)
  if (cond_predict_scale) {
    const auto scale_bias = embed.view({embed.size(0), 2, out_channels, 1});
    out = scale_bias.select(1, 0) * out + scale_bias.select(1, 1);
  } else {
    out = out + embed;
  }
  out = blocks[1]->as<Conv1dBlock>()->forward(out);
  return out + (residual_conv ? residual_conv->forward(x) : x);
}

Downsample1dImpl::Downsample1dImpl(int64_t channels) {
  conv = register_module("conv", nn::Conv1d(nn::Conv1dOptions(channels, channels, 3).stride(2).padding(1)));
}

Upsample1dImpl::Upsample1dImpl(int64_t channels) {
  conv = register_module(
      "conv", nn::ConvTranspose1d(nn::ConvTranspose1dOptions(channels, channels, 4).stride(2).padding(1)));
}

torch::Tensor Upsample1dImpl::forward(const torch::Tensor& x) {
  // Output 2m takes x[m - 1] through tap 3 and x[m] through tap 1, output 2m + 1 takes x[m] through tap 2 and
  // x[m + 1] through tap 0: a kernel-3 correlation over x[m - 1], x[m], x[m + 1] per parity.
  DND_CHECK(x.dim() == 3 && x.size(1) == conv->options.in_channels(), "Upsample1d: input must be (B, ",
            conv->options.in_channels(), ", L), got ", x.sizes());
  const auto taps = conv->weight.permute({1, 0, 2});  // (out, in, 4)
  const auto zero = torch::zeros_like(taps.select(2, 0));
  const auto weight = torch::cat({torch::stack({taps.select(2, 3), taps.select(2, 1), zero}, 2),
                                  torch::stack({zero, taps.select(2, 2), taps.select(2, 0)}, 2)});
  const int64_t batch = x.size(0), channels = taps.size(0), length = x.size(2);
  namespace F = torch::nn::functional;
  const auto bias = conv->bias.defined() ? torch::cat({conv->bias, conv->bias}) : torch::Tensor();
  const auto both = F::conv1d(x, weight, F::Conv1dFuncOptions().bias(bias).padding(1));
  return both.view({batch, 2, channels, length}).permute({0, 2, 3, 1}).reshape({batch, channels, 2 * length});
}

ConditionalUnet1DImpl::ConditionalUnet1DImpl(const UnetConfig& o) : options(o) {
  DND_CHECK(!o.down_dims.empty(), "ConditionalUnet1D needs at least one level in down_dims");
  const int64_t dsed = o.step_embed_dim;
  const int64_t cond_dim = dsed + o.global_cond_dim;
  auto make_block = [&](int64_t in, int64_t out) {
    return ConditionalResidualBlock1D(in, out, cond_dim, o.kernel_size, o.n_groups, o.cond_predict_scale);
  };

  std::vector<int64_t> all_dims{o.input_dim};
  all_dims.insert(all_dims.end(), o.down_dims.begin(), o.down_dims.end());
  const size_t levels = o.down_dims.size();

  // Construction order follows the Python module so that seeded initialisation is the same.
  diffusion_step_encoder = nn::Sequential();
  diffusion_step_encoder->push_back(SinusoidalStepEmbedding(dsed));
  diffusion_step_encoder->push_back(nn::Linear(dsed, dsed * 4));
  diffusion_step_encoder->push_back(nn::Mish());
  diffusion_step_encoder->push_back(nn::Linear(dsed * 4, dsed));

  const int64_t mid_dim = all_dims.back();
  mid_modules = nn::ModuleList();
  mid_modules->push_back(make_block(mid_dim, mid_dim));
  mid_modules->push_back(make_block(mid_dim, mid_dim));

  down_modules = nn::ModuleList();
  for (size_t i = 0; i < levels; ++i) {
    const int64_t in = all_dims[i], out = all_dims[i + 1];
    auto level = nn::ModuleList();
    level->push_back(make_block(in, out));
    level->push_back(make_block(out, out));
    if (i + 1 < levels) {
      level->push_back(Downsample1d(out));
    } else {
      level->push_back(nn::Identity());
    }
    down_modules->push_back(level);
  }

  up_modules = nn::ModuleList();
  for (size_t j = 0; j + 1 < levels; ++j) {  // pairs (all_dims[i], all_dims[i+1]) for i = levels-1 .. 1
    const size_t i = levels - 1 - j;
    const int64_t in = all_dims[i], out = all_dims[i + 1];
    auto level = nn::ModuleList();
    level->push_back(make_block(out * 2, in));
    level->push_back(make_block(in, in));
    level->push_back(Upsample1d(in));  // every up level upsamples: j < levels - 1 always holds here
    up_modules->push_back(level);
  }

  const int64_t start_dim = o.down_dims.front();
  final_conv = nn::Sequential();
  final_conv->push_back(Conv1dBlock(start_dim, start_dim, o.kernel_size, o.n_groups));
  final_conv->push_back(nn::Conv1d(nn::Conv1dOptions(start_dim, o.input_dim, 1)));

  register_module("mid_modules", mid_modules);
  register_module("diffusion_step_encoder", diffusion_step_encoder);
  register_module("up_modules", up_modules);
  register_module("down_modules", down_modules);
  register_module("final_conv", final_conv);
}

torch::Tensor ConditionalUnet1DImpl::forward(const torch::Tensor& sample, const torch::Tensor& timestep,
                                             const torch::Tensor& cond) {
  DND_CHECK(sample.dim() == 3 && sample.size(2) == options.input_dim,
            "ConditionalUnet1D: sample must be (B, H, ", options.input_dim, "), got ", sample.sizes());
  const int64_t batch = sample.size(0);
  const int64_t factor = int64_t{1} << (options.down_dims.size() - 1);
  DND_CHECK(sample.size(1) % factor == 0, "ConditionalUnet1D: horizon ", sample.size(1),
            " is not divisible by ", factor, " for ", options.down_dims.size(), " levels");
  DND_CHECK(cond.dim() == 2 && cond.size(0) == batch && cond.size(1) == options.global_cond_dim,
            "ConditionalUnet1D: cond must be (", batch, ", ", options.global_cond_dim, "), got ",
            cond.sizes());
  torch::Tensor steps = timestep.to(sample.device());
  if (steps.dim() == 0) steps = steps.expand({batch});
  DND_CHECK(steps.dim() == 1 && steps.size(0) == batch, "ConditionalUnet1D: timestep must be a scalar or (",
            batch, ",), got ", timestep.sizes());

  const auto global_feature = torch::cat({diffusion_step_encoder->forward(steps), cond}, -1);
  auto x = sample.transpose(1, 2);  // (B, input_dim, H)
  std::vector<torch::Tensor> skips;
  for (const auto& level_module : *down_modules) {
    auto& level = *level_module->as<nn::ModuleList>();
    x = level[0]->as<ConditionalResidualBlock1D>()->forward(x, global_feature);
    x = level[1]->as<ConditionalResidualBlock1D>()->forward(x, global_feature);
    skips.push_back(x);
    if (auto down = level[2]->as<Downsample1d>()) x = down->forward(x);
  }
  for (const auto& block : *mid_modules)
    x = block->as<ConditionalResidualBlock1D>()->forward(x, global_feature);
  for (const auto& level_module : *up_modules) {
    auto& level = *level_module->as<nn::ModuleList>();
    x = torch::cat({x, skips.back()}, 1);
    skips.pop_back();
    x = level[0]->as<ConditionalResidualBlock1D>()->forward(x, global_feature);
    x = level[1]->as<ConditionalResidualBlock1D>()->forward(x, global_feature);
    x = level[2]->as<Upsample1d>()->forward(x);
  }
  return final_conv->forward(x).transpose(1, 2);
}

int64_t count_parameters(const torch::nn::Module& module) {
  int64_t n = 0;
  for (const auto& p : module.parameters(true)) n += p.numel();
  return n;
}

}  // namespace dnd::models
