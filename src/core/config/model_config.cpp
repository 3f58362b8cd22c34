#include "src/core/config/model_config.h"

#include "src/core/check.h"

namespace dnd {
namespace {

// Layer widths, kernel sizes and strides: every entry >= 1 (a zero or negative width would build an empty
// layer).
void check_positive_entries(const std::string& key, const std::vector<int64_t>& values) {
  for (size_t i = 0; i < values.size(); ++i) {
    if (values[i] < 1) throw ConfigError(str_cat(key, "[", i, "]"), str_cat("must be >= 1, got ", values[i]));
  }
}

}  // namespace

void UnetConfig::validate() const {
  if (input_dim < 1) throw ConfigError("model.unet.input_dim", "must be >= 1");
  if (global_cond_dim < 0) throw ConfigError("model.unet.global_cond_dim", "must be >= 0");
  if (step_embed_dim < 4 || step_embed_dim % 2 != 0) {
    throw ConfigError("model.unet.step_embed_dim", str_cat("must be even and >= 4, got ", step_embed_dim));
  }
  if (down_dims.empty())
    throw ConfigError("model.unet.down_dims", "needs at least one level, e.g. [64, 128, 256]");
  check_positive_entries("model.unet.down_dims", down_dims);
  for (size_t i = 0; i < down_dims.size(); ++i) {
    if (n_groups < 1 || down_dims[i] % n_groups != 0) {
      throw ConfigError(
          "model.unet.n_groups",
          str_cat(n_groups, " groups do not divide model.unet.down_dims[", i, "] = ", down_dims[i]));
    }
  }
  if (kernel_size < 1 || kernel_size % 2 == 0) {
    throw ConfigError("model.unet.kernel_size", str_cat("must be odd and >= 1, got ", kernel_size));
  }
}

void VintConfig::validate() const {
  if (encoding_size < 1) throw ConfigError("model.vint.encoding_size", "must be >= 1");
  if (context_size < 0) throw ConfigError("model.vint.context_size", "must be >= 0");
  if (attention_heads < 1 || encoding_size % attention_heads != 0) {
    throw ConfigError(
        "model.vint.attention_heads",
        str_cat(attention_heads, " heads do not divide model.vint.encoding_size = ", encoding_size));
  }
  if (attention_layers < 1) throw ConfigError("model.vint.attention_layers", "must be >= 1");
  if (ff_dim_factor < 1) throw ConfigError("model.vint.ff_dim_factor", "must be >= 1");
  for (const double p : {transformer_dropout, encoder_dropout, drop_connect_rate}) {
    if (!(0 <= p && p < 1))
      throw ConfigError("model.vint", "dropout and drop-connect rates must be in [0, 1)");
  }
  if (small_cnn_channels.empty())
    throw ConfigError("model.vint.small_cnn_channels", "needs at least one stage");
  check_positive_entries("model.vint.small_cnn_channels", small_cnn_channels);
}

void KittiCnnConfig::validate() const {
  for (const auto& [key, values] :
       {std::pair{"model.kitti_cnn.channels", &channels}, std::pair{"model.kitti_cnn.kernels", &kernels},
        std::pair{"model.kitti_cnn.strides_h", &strides_h},
        std::pair{"model.kitti_cnn.strides_w", &strides_w}}) {
    check_positive_entries(key, *values);
  }
  const size_t layers = channels.size();
  if (layers == 0 || kernels.size() != layers || strides_h.size() != layers || strides_w.size() != layers) {
    throw ConfigError("model.kitti_cnn.kernels",
                      "channels, kernels, strides_h, strides_w: one entry per layer");
  }
  if (!(layer_norm_eps > 0)) throw ConfigError("model.kitti_cnn.layer_norm_eps", "must be > 0");
  if (hidden_dim < 1 || feature_dim < 1)
    throw ConfigError("model.kitti_cnn.feature_dim", "hidden_dim and feature_dim must be >= 1");
  if (!(0 <= dropout && dropout < 1)) throw ConfigError("model.kitti_cnn.dropout", "must be in [0, 1)");
}

void FusionConfig::validate() const {
  check_positive_entries("model.fusion.hidden_dims", hidden_dims);
}

void ModelConfig::validate() const {
  unet.validate();
  vint.validate();
  kitti_cnn.validate();
  fusion.validate();
}

}  // namespace dnd
