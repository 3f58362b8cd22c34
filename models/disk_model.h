// The disk task's model, for every method of the paper's disk table: the ViNT sensor (`vision_encoder.*`)
// and the head of the method (disk.method):
//   dnd           `noise_pred_net.*`: the diffusion update (ConditionalUnet1D and the DDPM schedule)
//   vint          `output_layer`: Linear(E, 2), the normalised position (the reference's VinT_only)
//   piecewise_kf  `output_layer`: Linear(E, 2), the observed position z_t (the sensor of VinT (w.o. pred));
//                 its noise covariances are fitted, not trained, and live in the checkpoint's `extra`
//   backprop_kf   `output_layer`: Linear(E, 5), z_t (2) and the Cholesky factor of R_t (3, see
//                 src/filters/kalman.h); `process_noise_log_std` (4): the learned diagonal of Q
//   lstm          `lstm` (input E + 2: the feature and the normalised prior), `output_layer` Linear(H, 2)
//   transformer   `sequence_input` Linear(E + 2, E), `sequence_position`, `sequence_encoder` (pre-norm
//                 layers over the last N frames' tokens), `output_layer` Linear(E, 2)
// E = model.vint.encoding_size. DnD's parameter names equal the official DnD wrapper's, so official
// checkpoints import strictly. The filters that use these parts are in src/filters/.
#pragma once

#include <torch/nn.h>

#include "models/diffusion_update.h"
#include "models/vint.h"
#include "src/core/config.h"

namespace dnd::models {

struct DiskModelImpl : torch::nn::Module {
  explicit DiskModelImpl(const Config& config);

  Vint vision_encoder{nullptr};
  DiffusionUpdate update{nullptr};  // dnd: registered as "noise_pred_net" through its U-Net
  torch::nn::Linear output_layer{nullptr};
  torch::Tensor process_noise_log_std;  // backprop_kf
  torch::nn::LSTM lstm{nullptr};
  torch::nn::Linear sequence_input{nullptr};
  PositionalEncoding sequence_position{nullptr};
  PreNormTransformerEncoder sequence_encoder{nullptr};

  std::string method;  // disk.method
};
TORCH_MODULE(DiskModel);

}  // namespace dnd::models
