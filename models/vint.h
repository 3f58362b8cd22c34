// ViNT sensor model of the disk task (DnDFilter's ViNT, docs/design.md §4): every 3-channel image
// is encoded by one shared per-image encoder, compressed to a token, and the tokens of one sample are mixed
// by a pre-norm transformer and averaged into the condition c_t. Parameter names equal the official state
// dict
// (`obs_encoder.*`, `compress_obs_enc`, `positional_encoding.pos_enc`, `sa_layer.*`,
// `sa_encoder.layers.N.*`).
//
// With N = context_size + 1 tokens and E = encoding_size:
//   forward(obs)            obs (B, 3N, H, W) -> c_t (B, E); image s of sample b is channels 3s..3s+2
//   encode_images(images)   images (M, 3, H, W) -> tokens (M, E): encoder, global average pool, dropout
//                           (encoder_dropout, training only), compress_obs_enc. Independent per image, so a
//                           caller may cache the tokens of images it has seen.
//   aggregate(tokens)       tokens (B, N, E) -> c_t (B, E): + position encoding, transformer layers, mean
//   over
//                           the N tokens (no mask).
//   forward(obs) == aggregate(encode_images(images stacked slot-major).view(N, B, E).transpose(0, 1)), where
//   slot-major means row s*B + b holds image s of sample b, as in the official code.
//
// Images are expected as the official model gets them (float32, ImageNet-normalised in the reference data
// path); the model itself does no normalisation. The official EfficientNet-B0 encoder is built for 128x128
// inputs in the disk task (any size >= 32 works; see efficientnet_b0.h on padding).
#pragma once

#include <torch/nn.h>

#include <cstdint>
#include <vector>

#include "models/efficientnet_b0.h"
#include "src/core/config.h"

namespace dnd::models {

// Sinusoidal position encoding of the official ViNT: buffer pos_enc (1, max_len, dim) with
// pos_enc[p, 2i] = sin(p / 10000^(2i/dim)), pos_enc[p, 2i+1] = cos(p / 10000^(2i/dim)).
// forward(x (B, N, dim)) -> x + pos_enc[:, :N] for N <= max_len.
struct PositionalEncodingImpl : torch::nn::Module {
  PositionalEncodingImpl(int64_t dim, int64_t max_len);
  torch::Tensor forward(const torch::Tensor& x);
  torch::Tensor pos_enc;
};
TORCH_MODULE(PositionalEncoding);

// Multi-head self-attention with torch.nn.MultiheadAttention's parameter names: in_proj_weight (3E, E) with
// rows q; k; v, in_proj_bias (3E), out_proj (Linear E -> E). Scaled dot product, softmax over keys, dropout
// on the attention weights in training. x (B, N, E) batch-first -> (B, N, E).
// Where no gradient is recorded, the projections of a few tokens run as models/fast/cpu_kernels.h's
// linear_for_inference unless inference_kernels is false (the official module's way, for the bench).
struct SelfAttentionImpl : torch::nn::Module {
  SelfAttentionImpl(int64_t embed_dim, int64_t num_heads, double dropout);
  torch::Tensor forward(const torch::Tensor& x);

  int64_t embed_dim, num_heads;
  double dropout;
  bool inference_kernels = true;
  torch::Tensor in_proj_weight, in_proj_bias;
  torch::nn::Linear out_proj{nullptr};
};
TORCH_MODULE(SelfAttention);

// torch.nn.TransformerEncoderLayer(d, heads, ff, dropout, activation="gelu", batch_first=True,
// norm_first=True) with its parameter names (self_attn, linear1, linear2, norm1, norm2). Pre-norm:
//   x = x + dropout1(self_attn(norm1(x)));  x = x + dropout2(linear2(dropout(gelu(linear1(norm2(x))))))
// GELU is the exact erf form, LayerNorm eps 1e-5. x (B, N, d) -> (B, N, d). inference_kernels as in
// SelfAttention, for linear1 and linear2.
struct PreNormEncoderLayerImpl : torch::nn::Module {
  PreNormEncoderLayerImpl(int64_t d_model, int64_t num_heads, int64_t ff_dim, double dropout);
  torch::Tensor forward(const torch::Tensor& x);

  double dropout;
  bool inference_kernels = true;
  SelfAttention self_attn{nullptr};
  torch::nn::Linear linear1{nullptr}, linear2{nullptr};
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr};
};
TORCH_MODULE(PreNormEncoderLayer);

// torch.nn.TransformerEncoder without a final norm: child `layers` (ModuleList of PreNormEncoderLayer)
// applied in order. x (B, N, d) -> (B, N, d).
struct PreNormTransformerEncoderImpl : torch::nn::Module {
  PreNormTransformerEncoderImpl(int64_t num_layers, int64_t d_model, int64_t num_heads, int64_t ff_dim,
                                double dropout);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::ModuleList layers{nullptr};
};
TORCH_MODULE(PreNormTransformerEncoder);

// The cheap encoder of the cpu preset (model.vint.encoder = "small-cnn"): per entry c of small_cnn_channels a
// stage Conv2d 3x3 / stride 2 / pad 1 (no bias), GroupNorm, SiLU; then per channel the global average and the
// spatial soft-argmax (expected x and y in [-1, 1] under the softmax over positions), which keeps where
// things are. Child names: stages.<i>.{0 (conv), 1 (norm)}. x (B, 3, H, W) -> (B, 3 * channels.back()).
// Inference (eval mode, no gradient recorded) on the CPU runs in channels-last with models/fast/cpu_kernels.h's
// conv_for_inference, group_norm_swish and spatial_soft_argmax_pool unless inference_kernels is false (equal
// to float rounding).
struct SmallCnnEncoderImpl : torch::nn::Module {
  SmallCnnEncoderImpl(int64_t in_channels, const std::vector<int64_t>& channels);
  torch::Tensor forward_pooled(const torch::Tensor& x);
  int64_t in_channels, out_width;
  torch::nn::ModuleList stages{nullptr};
  bool inference_kernels = true;
};
TORCH_MODULE(SmallCnnEncoder);

struct VintImpl : torch::nn::Module {
  explicit VintImpl(const VintConfig& config);

  torch::Tensor forward(const torch::Tensor& obs);
  torch::Tensor encode_images(const torch::Tensor& images);
  torch::Tensor aggregate(const torch::Tensor& tokens);
  // The parameters of encode_images (obs_encoder.*, compress_obs_enc.*), e.g. to keep them fixed.
  std::vector<torch::Tensor> image_encoder_parameters();
  // Whether inference (no gradient recorded) uses the CPU kernels of models/fast/cpu_kernels.h in the encoder
  // (EfficientNetB0::inference_kernels, SmallCnnEncoder::inference_kernels), compress_obs_enc and the transformer (true by default); false runs
  // every module as the official network does (the bench's reference way of stepping).
  void use_inference_kernels(bool on);

  int64_t num_tokens() const { return config.context_size + 1; }
  int64_t encoding_size() const { return config.encoding_size; }
  int64_t encoder_width() const { return encoder_width_; }

  VintConfig config;
  // Exactly one of the two is set; it is registered as "obs_encoder".
  EfficientNetB0 efficientnet{nullptr};
  SmallCnnEncoder small_cnn{nullptr};
  torch::nn::Linear compress_obs_enc{nullptr};
  PositionalEncoding positional_encoding{nullptr};
  PreNormEncoderLayer sa_layer{nullptr};  // the official template layer: loaded, never used in forward
  PreNormTransformerEncoder sa_encoder{nullptr};

 private:
  int64_t encoder_width_;
  bool inference_kernels_ = true;  // for compress_obs_enc (use_inference_kernels)
};
TORCH_MODULE(Vint);

}  // namespace dnd::models
