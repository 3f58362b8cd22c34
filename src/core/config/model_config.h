// The networks: the noise-prediction U-Net, the disk task's ViNT, the KITTI sensor CNN and its fusion.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dnd {

// ConditionalUnet1D (diffusion_policy), reference values of the disk task (docs/design.md §2).
struct UnetConfig {
  int64_t input_dim = 2;
  int64_t global_cond_dim = 256;
  int64_t step_embed_dim = 256;
  std::vector<int64_t> down_dims = {64, 128, 256};
  int64_t kernel_size = 3;
  int64_t n_groups = 8;
  bool cond_predict_scale = false;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("input_dim", input_dim, "channels of the diffused sample (the state dimension)");
    v.field("global_cond_dim", global_cond_dim, "width of the condition c_t");
    v.field("step_embed_dim", step_embed_dim, "sinusoidal diffusion-step embedding width");
    v.field("down_dims", down_dims, "channels per U-Net level");
    v.field("kernel_size", kernel_size, "Conv1d kernel size (odd)");
    v.field("n_groups", n_groups, "GroupNorm groups; must divide every level's channels");
    v.field("cond_predict_scale", cond_predict_scale,
            "FiLM with scale and bias instead of bias only (false = the reference)");
  }
};

// ViNT sensor model of the disk task (docs/design.md §4): a per-image encoder shared by all
// tokens, Linear to encoding_size, sinusoidal position encoding, pre-norm transformer, mean over tokens.
struct VintConfig {
  std::string encoder = "efficientnet-b0";
  int64_t context_size = 4;
  int64_t encoding_size = 256;
  int64_t attention_heads = 4;
  int64_t attention_layers = 4;
  int64_t ff_dim_factor = 4;
  double transformer_dropout = 0.1;
  double encoder_dropout = 0.2;
  double drop_connect_rate = 0.2;
  std::vector<int64_t> small_cnn_channels = {32, 64, 128, 256};

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.choice("encoder", encoder, {"efficientnet-b0", "small-cnn"},
             "per-image encoder: efficientnet-b0 (the paper) or small-cnn (the cpu presets)");
    v.field("context_size", context_size,
            "tokens = context_size + 1 (the paper: 4 frames and the prediction heatmap)");
    v.field("encoding_size", encoding_size, "token width = width of the condition c_t");
    v.field("attention_heads", attention_heads, "heads per transformer layer");
    v.field("attention_layers", attention_layers, "transformer layers");
    v.field("ff_dim_factor", ff_dim_factor, "feed-forward width / encoding_size");
    v.field("transformer_dropout", transformer_dropout, "dropout inside the transformer layers");
    v.field("encoder_dropout", encoder_dropout,
            "dropout on the pooled encoder features (EfficientNet's top dropout; training only)");
    v.field("drop_connect_rate", drop_connect_rate,
            "EfficientNet stochastic depth, scaled by block index / 16 (training only)");
    v.field("small_cnn_channels", small_cnn_channels, "channels of the small-cnn encoder's stride-2 stages");
  }
};

// KITTI sensor CNN (docs/design.md §9, Kloss et al.): 4 convs (ReLU, then LayerNorm over
// channels per pixel), flatten, dropout, FC, FC -> the feature f_t; linear heads give (v, omega).
struct KittiCnnConfig {
  std::vector<int64_t> channels = {16, 16, 16, 16};
  std::vector<int64_t> kernels = {7, 5, 5, 5};
  std::vector<int64_t> strides_h = {1, 1, 1, 2};
  std::vector<int64_t> strides_w = {1, 2, 2, 2};
  std::string padding = "valid";
  bool layer_norm = true;
  double layer_norm_eps = 1e-3;
  double dropout = 0.3;
  int64_t hidden_dim = 128;
  int64_t feature_dim = 128;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("channels", channels, "output channels of the 4 convolutions");
    v.field("kernels", kernels, "kernel sizes of the convolutions");
    v.field("strides_h", strides_h, "vertical strides");
    v.field("strides_w", strides_w, "horizontal strides");
    v.choice("padding", padding, {"valid", "same"},
             "convolution padding (Kloss et al.: valid, 16x15x16 features)");
    v.field("layer_norm", layer_norm, "LayerNorm over channels after each convolution");
    v.field("layer_norm_eps", layer_norm_eps, "LayerNorm epsilon");
    v.field("dropout", dropout, "dropout on the flattened features (training only)");
    v.field("hidden_dim", hidden_dim, "width of the first fully connected layer");
    v.field("feature_dim", feature_dim, "width of the feature f_t");
  }
};

// KITTI fusion: c_t = concat(f_t, normalised x_hat_t), optionally through an MLP.
struct FusionConfig {
  std::vector<int64_t> hidden_dims;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.field("hidden_dims", hidden_dims,
            "widths of Linear + Mish layers after the concatenation (the last is the condition width); "
            "empty = concatenation only");
  }
};

struct ModelConfig {
  UnetConfig unet;
  VintConfig vint;
  KittiCnnConfig kitti_cnn;
  FusionConfig fusion;

  void validate() const;  // throws ConfigError naming the key and what is allowed

  template <class V>
  void visit(V& v) {
    v.section("unet", unet);
    v.section("vint", vint);
    v.section("kitti_cnn", kitti_cnn);
    v.section("fusion", fusion);
  }
};

}  // namespace dnd
