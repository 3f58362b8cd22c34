#include "src/filters/disk_sensor_filter.h"

#include <torch/torch.h>

#include "src/core/check.h"

namespace dnd::filters {

DiskSensorFilter::DiskSensorFilter(models::DiskModel model, Config config)
    : DiskFeatureFilter(std::move(model), std::move(config)) {
  DND_CHECK(model_->output_layer, "filter 'sensor' reads a model's linear head; disk.method ",
            config_.disk.method, " has none (use a checkpoint of vint, piecewise_kf or backprop_kf)");
  DND_CHECK(!config_.disk.use_prediction,
            "filter 'sensor' reads a head that sees the frames only; this checkpoint "
            "has disk.use_prediction true (use a VinT (w.o. pred) or filter-baseline checkpoint)");
}

Belief DiskSensorFilter::update(const torch::Tensor& feature) {
  return {model_->output_layer->forward(feature).slice(1, 0, 2) * config_.disk.data.position_scale};
}

}  // namespace dnd::filters
