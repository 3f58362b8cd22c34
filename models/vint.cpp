#include "models/vint.h"

#include <torch/torch.h>

#include <cmath>

#include "models/fast/cpu_kernels.h"
#include "src/core/check.h"
#include "src/core/core_team.h"

namespace dnd::models {

namespace nn = torch::nn;
namespace F = torch::nn::functional;

namespace {
constexpr int64_t kImageChannels = 3;

// F::linear, by models/fast/cpu_kernels.h's few-rows pass where it applies and `kernels` (inference_kernels).
torch::Tensor linear(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias, bool kernels) {
  return kernels ? linear_for_inference(x, weight, bias) : F::linear(x, weight, bias);
}
}  // namespace

PositionalEncodingImpl::PositionalEncodingImpl(int64_t dim, int64_t max_len) {
  DND_CHECK(dim > 0 && dim % 2 == 0, "PositionalEncoding: dim must be even and positive, got ", dim);
  DND_CHECK(max_len > 0, "PositionalEncoding: max_len must be positive, got ", max_len);
  // Computed in float32 in the same order as the official module, so the buffer matches it bit for bit.
  const auto position = torch::arange(max_len, torch::kFloat32).unsqueeze(1);
  const auto div_term =
      torch::exp(torch::arange(0, dim, 2, torch::kFloat32) * static_cast<float>(-std::log(10000.0) / dim));
  auto pe = torch::zeros({max_len, dim});
  pe.index_put_({torch::indexing::Slice(), torch::indexing::Slice(0, torch::indexing::None, 2)},
                torch::sin(position * div_term));
  pe.index_put_({torch::indexing::Slice(), torch::indexing::Slice(1, torch::indexing::None, 2)},
                torch::cos(position * div_term));
  pos_enc = register_buffer("pos_enc", pe.unsqueeze(0));
}

torch::Tensor PositionalEncodingImpl::forward(const torch::Tensor& x) {
  DND_CHECK(x.dim() == 3 && x.size(1) <= pos_enc.size(1) && x.size(2) == pos_enc.size(2),
            "PositionalEncoding: input must be (B, N <= ", pos_enc.size(1), ", ", pos_enc.size(2), "), got ",
            x.sizes());
  return x + pos_enc.narrow(1, 0, x.size(1));
}

SelfAttentionImpl::SelfAttentionImpl(int64_t embed_dim_, int64_t num_heads_, double dropout_)
    : embed_dim(embed_dim_), num_heads(num_heads_), dropout(dropout_) {
  DND_CHECK(num_heads > 0 && embed_dim % num_heads == 0, "SelfAttention: embed_dim ", embed_dim,
            " is not divisible by num_heads ", num_heads);
  // Initialised as torch.nn.MultiheadAttention: Xavier-uniform input projection, zero biases.
  in_proj_weight = register_parameter("in_proj_weight", torch::empty({3 * embed_dim, embed_dim}));
  in_proj_bias = register_parameter("in_proj_bias", torch::zeros({3 * embed_dim}));
  out_proj = register_module("out_proj", nn::Linear(embed_dim, embed_dim));
  torch::NoGradGuard no_grad;
  nn::init::xavier_uniform_(in_proj_weight);
  out_proj->bias.zero_();
}

torch::Tensor SelfAttentionImpl::forward(const torch::Tensor& x) {
  const int64_t batch = x.size(0), tokens = x.size(1), head_dim = embed_dim / num_heads;
  // (B, N, 3E) -> (3, B, heads, N, head_dim): q, k, v without copies.
  const auto qkv = linear(x, in_proj_weight, in_proj_bias, inference_kernels)
                       .view({batch, tokens, 3, num_heads, head_dim})
                       .permute({2, 0, 3, 1, 4});
  const auto q = qkv[0] * (1.0 / std::sqrt(static_cast<double>(head_dim)));
  // ViNT's sequences are a handful of tokens: there the products are broadcast multiply-and-sums, since
  // LibTorch's CPU bmm loops over its B x heads tiny matrices one select at a time (forward and backward);
  // longer sequences take the matrix products. Both are the same sums in another order.
  const bool short_sequence = tokens <= 16;
  auto scores = short_sequence ? (q.unsqueeze(3) * qkv[1].unsqueeze(2)).sum(-1)
                               : torch::matmul(q, qkv[1].transpose(-2, -1));
  auto weights = torch::softmax(scores, -1);  // (B, heads, N, N)
  if (dropout > 0 && is_training()) weights = torch::dropout(weights, dropout, /*train=*/true);
  const auto heads = short_sequence ? (weights.unsqueeze(-1) * qkv[2].unsqueeze(2)).sum(3)
                                    : torch::matmul(weights, qkv[2]);  // (B, heads, N, head_dim)
  const auto context = heads.transpose(1, 2).reshape({batch, tokens, embed_dim});
  return linear(context, out_proj->weight, out_proj->bias, inference_kernels);
}

PreNormEncoderLayerImpl::PreNormEncoderLayerImpl(int64_t d_model, int64_t num_heads, int64_t ff_dim,
                                                 double dropout_)
    : dropout(dropout_) {
  DND_CHECK(dropout >= 0 && dropout < 1, "PreNormEncoderLayer: dropout must be in [0, 1), got ", dropout);
  self_attn = register_module("self_attn", SelfAttention(d_model, num_heads, dropout));
  linear1 = register_module("linear1", nn::Linear(d_model, ff_dim));
  linear2 = register_module("linear2", nn::Linear(ff_dim, d_model));
  norm1 = register_module("norm1", nn::LayerNorm(nn::LayerNormOptions({d_model}).eps(1e-5)));
  norm2 = register_module("norm2", nn::LayerNorm(nn::LayerNormOptions({d_model}).eps(1e-5)));
}

torch::Tensor PreNormEncoderLayerImpl::forward(const torch::Tensor& x) {
  const bool train = is_training() && dropout > 0;
  auto h = self_attn->forward(norm1->forward(x));
  if (train) h = torch::dropout(h, dropout, true);
  const auto y = x + h;
  // exact (erf) GELU, LibTorch's default
  h = torch::gelu(linear(norm2->forward(y), linear1->weight, linear1->bias, inference_kernels));
  if (train) h = torch::dropout(h, dropout, true);
  h = linear(h, linear2->weight, linear2->bias, inference_kernels);
  if (train) h = torch::dropout(h, dropout, true);
  return y + h;
}

PreNormTransformerEncoderImpl::PreNormTransformerEncoderImpl(int64_t num_layers, int64_t d_model,
                                                             int64_t num_heads, int64_t ff_dim,
                                                             double dropout) {
  DND_CHECK(num_layers > 0, "PreNormTransformerEncoder: needs at least one layer, got ", num_layers);
  layers = nn::ModuleList();
  for (int64_t i = 0; i < num_layers; ++i)
    layers->push_back(PreNormEncoderLayer(d_model, num_heads, ff_dim, dropout));
  register_module("layers", layers);
}

torch::Tensor PreNormTransformerEncoderImpl::forward(const torch::Tensor& x) {
  auto h = x;
  for (const auto& layer : *layers) h = layer->as<PreNormEncoderLayer>()->forward(h);
  return h;
}

namespace {
constexpr int64_t kSmallCnnStride = 2, kSmallCnnPadding = 1;  // of each stage's 3x3 convolution
}  // namespace

SmallCnnEncoderImpl::SmallCnnEncoderImpl(int64_t in_channels_, const std::vector<int64_t>& channels)
    : in_channels(in_channels_) {
  DND_CHECK(!channels.empty(), "SmallCnnEncoder: small_cnn_channels must not be empty");
  stages = nn::ModuleList();
  int64_t in = in_channels;
  for (const int64_t c : channels) {
    DND_CHECK(c > 0, "SmallCnnEncoder: channel counts must be positive, got ", c);
    auto stage = nn::Sequential();
    stage->push_back(
        nn::Conv2d(nn::Conv2dOptions(in, c, 3).stride(kSmallCnnStride).padding(kSmallCnnPadding).bias(false)));
    stage->push_back(efficientnet_group_norm(c));
    stage->push_back(nn::SiLU());
    stages->push_back(stage);
    in = c;
  }
  register_module("stages", stages);
  out_width = 3 * in;  // mean, and the expected x and y of each channel's spatial softmax
}

torch::Tensor SmallCnnEncoderImpl::forward_pooled(const torch::Tensor& x) {
  DND_CHECK(x.dim() == 4 && x.size(1) == in_channels, "SmallCnnEncoder: input must be (B, ", in_channels,
            ", H, W), got ", x.sizes());
  const bool kernels = inference_kernels && !is_training() && !at::GradMode::is_enabled() && x.is_cpu() &&
                       x.scalar_type() == torch::kFloat32;
  auto h = kernels ? x.contiguous(at::MemoryFormat::ChannelsLast) : x;
  // Its maps are too small to share over a CoreTeam: with its GroupNorms shared over two cores an image took
  // 0.263 against 0.242 ms (docs/performance.md), so the kernels run on this thread alone.
  const CoreTeam::Use alone(nullptr);
  for (const auto& stage : *stages) {
    auto& layers = *stage->as<nn::Sequential>();
    if (!kernels) {
      h = layers.forward(h);
      continue;
    }
    h = conv_for_inference(h, layers.ptr<nn::Conv2dImpl>(0)->weight, kSmallCnnStride, kSmallCnnPadding);
    h = group_norm_swish(h, nn::GroupNorm(layers.ptr<nn::GroupNormImpl>(1)), /*swish=*/true);
  }
  // Global average pooling alone is (nearly) translation invariant and a shallow CNN has a small receptive
  // field, so it could not say where the disk is; the spatial soft-argmax keeps that: per channel, the
  // softmax over positions gives the expected coordinates in [-1, 1].
  if (kernels) return spatial_soft_argmax_pool(h);
  const int64_t rows = h.size(2), cols = h.size(3);
  const auto weights = torch::softmax(h.flatten(2), -1).view({h.size(0), h.size(1), rows, cols});
  const auto xs = torch::linspace(-1, 1, cols, h.options()), ys = torch::linspace(-1, 1, rows, h.options());
  const auto expected_x = (weights.sum(2) * xs).sum(-1), expected_y = (weights.sum(3) * ys).sum(-1);
  return torch::cat({h.mean({2, 3}), expected_x, expected_y}, 1);
}

VintImpl::VintImpl(const VintConfig& c) : config(c) {
  DND_CHECK(c.context_size >= 0, "Vint: context_size must be >= 0, got ", c.context_size);
  DND_CHECK(c.encoding_size > 0 && c.attention_heads > 0 && c.encoding_size % c.attention_heads == 0,
            "Vint: encoding_size ", c.encoding_size, " must be a positive multiple of attention_heads ",
            c.attention_heads);
  DND_CHECK(c.encoder_dropout >= 0 && c.encoder_dropout < 1, "Vint: encoder_dropout must be in [0, 1), got ",
            c.encoder_dropout);
  // Registration order follows the official module.
  if (c.encoder == "efficientnet-b0") {
    EfficientNetB0Options eo;
    eo.in_channels = kImageChannels;
    eo.drop_connect_rate = c.drop_connect_rate;
    efficientnet = register_module("obs_encoder", EfficientNetB0(eo));
    encoder_width_ = EfficientNetB0Impl::kFeatureWidth;
  } else if (c.encoder == "small-cnn") {
    small_cnn = register_module("obs_encoder", SmallCnnEncoder(kImageChannels, c.small_cnn_channels));
    encoder_width_ = small_cnn->out_width;
  } else {
    throw Error(str_cat("Vint: unknown encoder '", c.encoder, "'; allowed: efficientnet-b0, small-cnn"));
  }
  compress_obs_enc = register_module("compress_obs_enc", nn::Linear(encoder_width_, c.encoding_size));
  positional_encoding =
      register_module("positional_encoding", PositionalEncoding(c.encoding_size, c.context_size + 2));
  const int64_t ff_dim = c.ff_dim_factor * c.encoding_size;
  sa_layer = register_module(
      "sa_layer", PreNormEncoderLayer(c.encoding_size, c.attention_heads, ff_dim, c.transformer_dropout));
  sa_encoder = register_module(
      "sa_encoder", PreNormTransformerEncoder(c.attention_layers, c.encoding_size, c.attention_heads, ff_dim,
                                              c.transformer_dropout));
  // The official encoder deep-copies the template layer, so every layer starts from the same values.
  torch::NoGradGuard no_grad;
  const auto template_params = sa_layer->named_parameters();
  for (const auto& layer : *sa_encoder->layers) {
    for (auto& p : layer->named_parameters()) p.value().copy_(template_params[p.key()]);
  }
}

torch::Tensor VintImpl::encode_images(const torch::Tensor& images) {
  DND_CHECK(images.dim() == 4 && images.size(1) == kImageChannels,
            "Vint::encode_images: images must be (M, 3, H, W), got ", images.sizes());
  auto features = efficientnet ? efficientnet->forward_pooled(images) : small_cnn->forward_pooled(images);
  if (config.encoder_dropout > 0 && is_training())
    features = torch::dropout(features, config.encoder_dropout, /*train=*/true);
  return linear(features, compress_obs_enc->weight, compress_obs_enc->bias, inference_kernels_);
}

void VintImpl::use_inference_kernels(bool on) {
  inference_kernels_ = on;
  if (efficientnet) efficientnet->inference_kernels = on;
  if (small_cnn) small_cnn->inference_kernels = on;
  const auto set = [on](PreNormEncoderLayerImpl& layer) {
    layer.inference_kernels = layer.self_attn->inference_kernels = on;
  };
  set(*sa_layer);
  for (const auto& layer : *sa_encoder->layers) set(*layer->as<PreNormEncoderLayer>());
}

std::vector<torch::Tensor> VintImpl::image_encoder_parameters() {
  auto out = efficientnet ? efficientnet->parameters() : small_cnn->parameters();
  for (const auto& p : compress_obs_enc->parameters()) out.push_back(p);
  return out;
}

torch::Tensor VintImpl::aggregate(const torch::Tensor& tokens) {
  DND_CHECK(tokens.dim() == 3 && tokens.size(1) == num_tokens() && tokens.size(2) == config.encoding_size,
            "Vint::aggregate: tokens must be (B, ", num_tokens(), ", ", config.encoding_size, "), got ",
            tokens.sizes());
  return sa_encoder->forward(positional_encoding->forward(tokens)).mean(1);
}

torch::Tensor VintImpl::forward(const torch::Tensor& obs) {
  const int64_t n = num_tokens();
  DND_CHECK(obs.dim() == 4 && obs.size(1) == kImageChannels * n, "Vint: obs must be (B, ", kImageChannels * n,
            ", H, W) for context_size ", config.context_size, ", got ", obs.sizes());
  const int64_t batch = obs.size(0), height = obs.size(2), width = obs.size(3);
  // (B, N*3, H, W) -> (N*B, 3, H, W) with row s*B + b = image s of sample b (slot-major, as the official
  // code).
  const auto images = obs.reshape({batch, n, kImageChannels, height, width})
                          .transpose(0, 1)
                          .reshape({n * batch, kImageChannels, height, width});
  const auto tokens = encode_images(images).view({n, batch, config.encoding_size}).transpose(0, 1);
  return aggregate(tokens);
}

}  // namespace dnd::models
