#include "models/disk_model.h"

#include <cmath>

namespace dnd::models {

DiskModelImpl::DiskModelImpl(const Config& config, const DiskParts& parts) {
  // Construction order as the reference (vision encoder first) keeps seeded initialisation comparable.
  vision_encoder = register_module("vision_encoder", Vint(config.model.vint));
  const int64_t e = config.model.vint.encoding_size;
  const auto& b = config.disk.baseline;
  const bool sequence = parts.lstm || parts.transformer;
  const bool sensor_head = b.sensor_head && (sequence || parts.process_noise);
  const int64_t reads = sensor_head && sequence ? 4 : 2;  // the prior (and the sensor's position) beside f_t
  if (parts.diffusion_update) {
    update = DiffusionUpdate(config.model.unet, config.diffusion);
    register_module("noise_pred_net", update->unet);
  }
  if (parts.lstm) {
    lstm = register_module("lstm", torch::nn::LSTM(torch::nn::LSTMOptions(e + reads, b.lstm_hidden).num_layers(b.lstm_layers)));
  }
  if (parts.transformer) {
    sequence_input = register_module("sequence_input", torch::nn::Linear(e + reads, e));
    sequence_position = register_module("sequence_position", PositionalEncoding(e, b.transformer_frames));
    sequence_encoder = register_module(
        "sequence_encoder", PreNormTransformerEncoder(b.transformer_layers, e, b.transformer_heads,
                                                      config.model.vint.ff_dim_factor * e,
                                                      config.model.vint.transformer_dropout));
  }
  if (sensor_head) {
    output_layer = register_module("output_layer", torch::nn::Linear(e, 2));
    if (parts.process_noise) noise_head = register_module("noise_head", torch::nn::Linear(e, 3));
    if (sequence) {  // zero: the sequence models start as the sensor alone (src/filters/disk_sequence_filter.h)
      sequence_head = register_module("sequence_head", torch::nn::Linear(parts.lstm ? b.lstm_hidden : e, 2));
      torch::NoGradGuard no_grad;
      sequence_head->weight.zero_();
      sequence_head->bias.zero_();
    }
  } else if (parts.head_outputs > 0) {
    const int64_t in = parts.lstm ? b.lstm_hidden : e;
    output_layer = register_module("output_layer", torch::nn::Linear(in, parts.head_outputs));
  }
  if (parts.process_noise) {
    const double q = std::log(b.kf_process_std);
    const double qv = b.kf_process_velocity_std < 0 ? q : std::log(b.kf_process_velocity_std);
    process_noise_log_std =
        register_parameter("process_noise_log_std", torch::tensor({q, q, qv, qv}, torch::kFloat32));
  }
}

}  // namespace dnd::models
