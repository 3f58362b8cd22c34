// The DnD model of the disk task: ViNT sensor (with the prediction heatmap as its last token) and the
// diffusion update. Parameter names equal the official DnD wrapper: `vision_encoder.*` (ViNT) and
// `noise_pred_net.*` (ConditionalUnet1D), so official checkpoints import strictly.
#pragma once

#include <torch/nn.h>

#include "models/diffusion_update.h"
#include "models/vint.h"
#include "src/core/config.h"

namespace dnd::models {

struct DndDiskImpl : torch::nn::Module {
  explicit DndDiskImpl(const Config& config);

  Vint vision_encoder{nullptr};
  // Registered under "noise_pred_net" through its U-Net; `update` also holds the noise schedule.
  DiffusionUpdate update{nullptr};
};
TORCH_MODULE(DndDisk);

}  // namespace dnd::models
