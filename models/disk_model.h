// The disk task's model: the ViNT sensor (`vision_encoder.*`) and the parts its method owns (each method's
// entry in src/filters/disk_methods.h says which), under these state-dict names:
//   diffusion_update  `noise_pred_net.*`: the diffusion update (ConditionalUnet1D and the DDPM schedule)
//   head_outputs = n  `output_layer`: Linear(E, n) (Linear(H, n) after the LSTM): the normalised position
//                     first (VinT, the sensor z_t), then what a method reads beside it (Backprop KF: the
//                     Cholesky factor of R_t, 3 values, see src/filters/kalman.h)
//   process_noise     `process_noise_log_std` (4): the learned diagonal of Q (Backprop KF)
//   lstm              `lstm` (input E + 2: the feature and the normalised prior)
//   transformer       `sequence_input` Linear(E + 2, E), `sequence_position`, `sequence_encoder` (pre-norm
//                     layers over the last N frames' tokens)
// E = model.vint.encoding_size, H = disk.baseline.lstm_hidden. DnD's parameter names equal the official DnD
// wrapper's, so official checkpoints import strictly. The filters that use these parts are in src/filters/.
#pragma once

#include <torch/nn.h>

#include "models/diffusion_update.h"
#include "models/vint.h"
#include "src/core/config.h"

namespace dnd::models {

// The parts a disk model holds besides ViNT (see above).
struct DiskParts {
  bool diffusion_update = false;
  int64_t head_outputs = 0;  // 0: no output_layer
  bool process_noise = false;
  bool lstm = false;
  bool transformer = false;
};

struct DiskModelImpl : torch::nn::Module {
  DiskModelImpl(const Config& config, const DiskParts& parts);

  Vint vision_encoder{nullptr};
  DiffusionUpdate update{nullptr};  // dnd: registered as "noise_pred_net" through its U-Net
  torch::nn::Linear output_layer{nullptr};
  // With disk.baseline.sensor_head (backprop_kf, lstm, transformer): output_layer is Linear(E, 2), the sensor's
  // position; noise_head Linear(E, 3) gives the Backprop KF's R, sequence_head Linear(H or E, 2) the sequence
  // models' delta.
  torch::nn::Linear noise_head{nullptr}, sequence_head{nullptr};
  torch::Tensor process_noise_log_std;
  torch::nn::LSTM lstm{nullptr};
  torch::nn::Linear sequence_input{nullptr};
  PositionalEncoding sequence_position{nullptr};
  PreNormTransformerEncoder sequence_encoder{nullptr};
};
TORCH_MODULE(DiskModel);

}  // namespace dnd::models
