#include "models/disk_model.h"

#include <cmath>

#include "src/core/check.h"

namespace dnd::models {

DiskModelImpl::DiskModelImpl(const Config& config) : method(config.disk.method) {
  // Construction order as the reference (vision encoder first) keeps seeded initialisation comparable.
  vision_encoder = register_module("vision_encoder", Vint(config.model.vint));
  const int64_t e = config.model.vint.encoding_size;
  const auto& b = config.disk.baseline;
  if (method == "dnd") {
    update = DiffusionUpdate(config.model.unet, config.diffusion);
    register_module("noise_pred_net", update->unet);
  } else if (method == "vint" || method == "piecewise_kf") {
    output_layer = register_module("output_layer", torch::nn::Linear(e, 2));
  } else if (method == "backprop_kf") {
    output_layer = register_module("output_layer", torch::nn::Linear(e, 5));
    process_noise_log_std = register_parameter(
        "process_noise_log_std", torch::full({4}, std::log(b.kf_process_std), torch::kFloat32));
  } else if (method == "lstm") {
    lstm = register_module("lstm", torch::nn::LSTM(torch::nn::LSTMOptions(e + 2, b.lstm_hidden).num_layers(b.lstm_layers)));
    output_layer = register_module("output_layer", torch::nn::Linear(b.lstm_hidden, 2));
  } else if (method == "transformer") {
    sequence_input = register_module("sequence_input", torch::nn::Linear(e + 2, e));
    sequence_position = register_module("sequence_position", PositionalEncoding(e, b.transformer_frames));
    sequence_encoder = register_module(
        "sequence_encoder", PreNormTransformerEncoder(b.transformer_layers, e, b.transformer_heads,
                                                      config.model.vint.ff_dim_factor * e,
                                                      config.model.vint.transformer_dropout));
    output_layer = register_module("output_layer", torch::nn::Linear(e, 2));
  } else {
    throw Error("disk.method '" + method + "' has no model");
  }
}

}  // namespace dnd::models
