#include "models/dnd_disk.h"

namespace dnd::models {

DndDiskImpl::DndDiskImpl(const Config& config) {
  // Construction order as the reference (vision encoder first) keeps seeded initialisation comparable.
  vision_encoder = register_module("vision_encoder", Vint(config.model.vint));
  update = DiffusionUpdate(config.model.unet, config.diffusion);
  register_module("noise_pred_net", update->unet);
}

}  // namespace dnd::models
