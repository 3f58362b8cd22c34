#include "models/efficientnet_b0.h"

#include <torch/torch.h>

#include <algorithm>
#include <string>

#include "models/fast/cpu_kernels.h"
#include "models/fast/recomputed_activations.h"
#include "src/core/check.h"

namespace dnd::models {

namespace nn = torch::nn;
namespace F = torch::nn::functional;

namespace {

// The stem and the stage widths of B0 (width multiplier 1, so no rounding applies).
constexpr int64_t kStemChannels = 32;
constexpr int64_t kHeadInChannels = 320;
constexpr int64_t kClasses = 1000;
// The official module fixes its "SAME" padding for this image size when it is built.
constexpr int64_t kConstructionImageSize = 224;

torch::Tensor swish(const torch::Tensor& x) {
  return torch::silu(x);
}

// norm(x), then Swish where `then_swish`; with `channel_means`, also the result's mean over space (B, C, 1, 1).
// In inference on the CPU one fused pass (models/fast/cpu_kernels.h); where a gradient is recorded, GroupNorm
// + Swish keeps only GroupNorm's input for the backward pass (models/fast/recomputed_activations.h: the same
// values and gradients, one activation less); else the modules.
torch::Tensor norm_swish(nn::GroupNorm norm, const torch::Tensor& x, bool then_swish,
                         torch::Tensor* channel_means = nullptr) {
  if (fused_group_norm_applies(x, norm)) return group_norm_swish(x, norm, then_swish, channel_means);
  const bool records_gradient = at::GradMode::is_enabled() && (x.requires_grad() || norm->weight.requires_grad());
  torch::Tensor y;
  if (then_swish && records_gradient) {
    y = group_norm_swish_recomputed(x, norm);
  } else {
    y = norm->forward(x);
    if (then_swish) y = swish(y);
  }
  if (channel_means) *channel_means = y.mean({2, 3}, /*keepdim=*/true);
  return y;
}

// The squeeze-and-excitation's gate sigmoid(expand(swish(reduce(squeezed)))) from the channel means
// squeezed (B, C, 1, 1) -> (B, C, 1, 1). Where the block runs its inference kernels (`fast`) and the rows are
// few, its two 1x1 convolutions of 1x1 maps run as linear layers on (B, C) through the few-rows pass
// (models/fast/cpu_kernels.h) and the activations in place: a convolution call costs some 20 us of dispatch
// and im2col here, 32 per image. Equal to the modules to float rounding.
torch::Tensor excitation_gate(const torch::Tensor& squeezed, nn::Conv2d reduce, nn::Conv2d expand,
                              bool fast) {
  const auto rows = squeezed.flatten(1);
  const auto reduce_weight = reduce->weight.flatten(1), expand_weight = expand->weight.flatten(1);
  if (!fast || !few_rows_linear_applies(rows, reduce_weight, reduce->bias))
    return torch::sigmoid(expand->forward(swish(reduce->forward(squeezed))));
  auto hidden = linear_for_inference(rows, reduce_weight, reduce->bias);
  torch::silu_(hidden);
  return linear_for_inference(hidden, expand_weight, expand->bias).sigmoid_().view_as(squeezed);
}

// TF "SAME" padding of a conv with kernel k and stride s for an input of size n: total, then split with the
// smaller half first. Returned in F::pad order for a square image (left, right, top, bottom).
std::vector<int64_t> same_padding(int64_t n, int64_t k, int64_t s) {
  const int64_t out = (n + s - 1) / s;
  const int64_t total = std::max<int64_t>((out - 1) * s + k - n, 0);
  const int64_t first = total / 2, second = total - total / 2;
  return {first, second, first, second};
}

// Whether F::pad is needed in front of a conv (asymmetric), else the conv's own symmetric padding suffices.
bool is_symmetric(const std::vector<int64_t>& pad) {
  return pad[0] == pad[1];
}

// Output size of a conv with "SAME" padding for the construction-time image size (EfficientNet-PyTorch's
// calculate_output_image_size).
int64_t same_output_size(int64_t n, int64_t stride) {
  return (n + stride - 1) / stride;
}

}  // namespace

nn::GroupNorm efficientnet_group_norm(int64_t channels) {
  const int64_t groups = std::max<int64_t>(channels / 16, 1);
  DND_CHECK(channels % groups == 0, "efficientnet_group_norm: ", channels,
            " channels are not divisible into ", groups, " groups");
  return nn::GroupNorm(nn::GroupNormOptions(groups, channels).eps(1e-5).affine(true));
}

std::vector<MBConvArgs> efficientnet_b0_blocks() {
  struct Stage {
    int64_t repeats, kernel, stride, expand, in, out;
  };
  // (repeats, kernel, stride, expand ratio, in -> out) of efficientnet-b0; se ratio 0.25 everywhere.
  const Stage stages[] = {{1, 3, 1, 1, 32, 16},  {2, 3, 2, 6, 16, 24},  {2, 5, 2, 6, 24, 40},
                          {3, 3, 2, 6, 40, 80},  {3, 5, 1, 6, 80, 112}, {4, 5, 2, 6, 112, 192},
                          {1, 3, 1, 6, 192, 320}};
  std::vector<MBConvArgs> blocks;
  for (const auto& st : stages) {
    blocks.push_back({st.kernel, st.stride, st.expand, st.in, st.out});
    for (int64_t r = 1; r < st.repeats; ++r) blocks.push_back({st.kernel, 1, st.expand, st.out, st.out});
  }
  return blocks;
}

MBConvBlockImpl::MBConvBlockImpl(const MBConvArgs& a) : args(a) {
  DND_CHECK(a.stride == 1 || a.stride == 2, "MBConvBlock: stride must be 1 or 2, got ", a.stride);
  DND_CHECK(a.kernel_size % 2 == 1, "MBConvBlock: kernel size must be odd, got ", a.kernel_size);
  const int64_t expanded = a.in_filters * a.expand_ratio;
  // Registration order follows the official block (expand, bn0, depthwise, bn1, se, project, bn2).
  if (a.expand_ratio != 1) {
    _expand_conv =
        register_module("_expand_conv", nn::Conv2d(nn::Conv2dOptions(a.in_filters, expanded, 1).bias(false)));
    _bn0 = register_module("_bn0", efficientnet_group_norm(expanded));
  }
  // The padding for stride 2 is the one computed for the even construction-time map size (see the header);
  // stride 1 always pads (k-1)/2 on both sides, which the conv does itself without a copy.
  depthwise_padding = same_padding(kConstructionImageSize, a.kernel_size, a.stride);
  auto dw =
      nn::Conv2dOptions(expanded, expanded, a.kernel_size).stride(a.stride).groups(expanded).bias(false);
  if (is_symmetric(depthwise_padding)) dw.padding(depthwise_padding[0]);
  _depthwise_conv = register_module("_depthwise_conv", nn::Conv2d(dw));
  _bn1 = register_module("_bn1", efficientnet_group_norm(expanded));
  const int64_t squeezed = std::max<int64_t>(1, static_cast<int64_t>(a.in_filters * a.se_ratio));
  _se_reduce = register_module("_se_reduce", nn::Conv2d(nn::Conv2dOptions(expanded, squeezed, 1)));
  _se_expand = register_module("_se_expand", nn::Conv2d(nn::Conv2dOptions(squeezed, expanded, 1)));
  _project_conv =
      register_module("_project_conv", nn::Conv2d(nn::Conv2dOptions(expanded, a.out_filters, 1).bias(false)));
  _bn2 = register_module("_bn2", efficientnet_group_norm(a.out_filters));
}

torch::Tensor MBConvBlockImpl::forward(const torch::Tensor& inputs, double drop_connect_rate) {
  torch::Tensor x = inputs;
  if (_expand_conv) x = norm_swish(_bn0, pointwise_conv_for_inference(x, _expand_conv->weight), true);
  torch::Tensor squeezed;  // (B, C, 1, 1): the mean over space
  x = depthwise(x);
  const bool inference_kernels = fused_group_norm_applies(x, _bn1);
  x = norm_swish(_bn1, x, true, &squeezed);

  const auto gate = excitation_gate(squeezed, _se_reduce, _se_expand, inference_kernels);
  // Without autograd x is this block's own temporary: gate it in place. With autograd the gated map is not
  // kept for the backward pass (models/fast/recomputed_activations.h).
  x = at::GradMode::is_enabled() ? gated_pointwise_conv_recomputed(x, gate, _project_conv->weight)
                                 : pointwise_conv_for_inference(x.mul_(gate), _project_conv->weight);
  x = norm_swish(_bn2, x, false);
  if (args.stride == 1 && args.in_filters == args.out_filters) {
    if (is_training() && drop_connect_rate > 0) {
      // Stochastic depth per sample: keep with probability 1 - rate and rescale the kept ones.
      const double keep = 1.0 - drop_connect_rate;
      const auto mask = torch::floor(torch::rand({x.size(0), 1, 1, 1}, x.options()) + keep);
      x = x / keep * mask;
    }
    x = x + inputs;
  }
  return x;
}

torch::Tensor MBConvBlockImpl::depthwise(const torch::Tensor& unpadded) {
  const auto& weight = _depthwise_conv->weight;
  if (depthwise_conv_applies(unpadded, weight, args.stride, depthwise_padding))
    return depthwise_conv_for_inference(unpadded, weight, depthwise_taps, args.stride, depthwise_padding);
  const auto x =
      is_symmetric(depthwise_padding) ? unpadded : F::pad(unpadded, F::PadFuncOptions(depthwise_padding));
  // LibTorch's CPU backward of a 5x5 depthwise convolution is slow on default-layout maps: in training the
  // map goes through it channels-last, where oneDNN's forward and backward together take a third to a half
  // of the time even with the two layout copies (EfficientNet-B0, batch 100 at 128x128: 230 ms less per
  // forward and backward). 3x3 kernels gain less than the copies cost on the large early maps.
  if (!(is_training() && x.is_cpu() && args.kernel_size == 5 && !x.is_contiguous(at::MemoryFormat::ChannelsLast)))
    return _depthwise_conv->forward(x);
  return _depthwise_conv->forward(x.contiguous(at::MemoryFormat::ChannelsLast)).contiguous();
}

EfficientNetB0Impl::EfficientNetB0Impl(const EfficientNetB0Options& o) : options(o) {
  DND_CHECK(o.in_channels > 0, "EfficientNetB0: in_channels must be positive, got ", o.in_channels);
  DND_CHECK(o.drop_connect_rate >= 0 && o.drop_connect_rate < 1,
            "EfficientNetB0: drop_connect_rate must be in [0, 1), got ", o.drop_connect_rate);
  stem_pad = same_padding(kConstructionImageSize, 3, 2);
  _conv_stem = register_module(
      "_conv_stem", nn::Conv2d(nn::Conv2dOptions(o.in_channels, kStemChannels, 3).stride(2).bias(false)));
  _bn0 = register_module("_bn0", efficientnet_group_norm(kStemChannels));

  _blocks = nn::ModuleList();
  int64_t image_size = same_output_size(kConstructionImageSize, 2);
  for (const auto& args : efficientnet_b0_blocks()) {
    // Every stride-2 block sees an even map when built for 224 (112, 56, 28, 14), which fixes its padding.
    DND_CHECK(args.stride == 1 || image_size % 2 == 0, "EfficientNetB0: odd construction map size ",
              image_size);
    _blocks->push_back(MBConvBlock(args));
    image_size = same_output_size(image_size, args.stride);
  }
  register_module("_blocks", _blocks);

  _conv_head = register_module("_conv_head",
                               nn::Conv2d(nn::Conv2dOptions(kHeadInChannels, kFeatureWidth, 1).bias(false)));
  _bn1 = register_module("_bn1", efficientnet_group_norm(kFeatureWidth));
  _fc = register_module("_fc", nn::Linear(kFeatureWidth, kClasses));
}

torch::Tensor EfficientNetB0Impl::forward(const torch::Tensor& x) {
  DND_CHECK(x.dim() == 4 && x.size(1) == options.in_channels, "EfficientNetB0: input must be (B, ",
            options.in_channels, ", H, W), got ", x.sizes());
  DND_CHECK(x.size(2) >= 32 && x.size(3) >= 32, "EfficientNetB0: input must be at least 32x32, got ",
            x.sizes());
  // Inference in channels-last layout: oneDNN's depthwise convolutions are 2-3x faster in it here
  // (docs/performance.md), and the GroupNorms run fused with their Swish on it; the layout carries through
  // the network. Training, and inference without inference_kernels, keep the input's layout (the fused
  // GroupNorm applies only to channels-last maps).
  const bool channels_last = !is_training() && inference_kernels;
  const auto input = channels_last ? x.contiguous(at::MemoryFormat::ChannelsLast) : x;
  auto h = norm_swish(_bn0, _conv_stem->forward(F::pad(input, F::PadFuncOptions(stem_pad))), true);
  const auto num_blocks = static_cast<double>(_blocks->size());
  for (size_t i = 0; i < _blocks->size(); ++i) {
    h = _blocks[i]->as<MBConvBlock>()->forward(
        h, options.drop_connect_rate * static_cast<double>(i) / num_blocks);
  }
  return norm_swish(_bn1, pointwise_conv_for_inference(h, _conv_head->weight), true);
}

torch::Tensor EfficientNetB0Impl::forward_pooled(const torch::Tensor& x) {
  return forward(x).mean({2, 3});
}

}  // namespace dnd::models
