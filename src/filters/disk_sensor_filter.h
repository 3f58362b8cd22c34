// The disk task's sensor alone (the "Sensor alone" reference row): the position z_t that the linear head of a
// model which sees the frames only (VinT (w.o. pred), Piecewise KF, Backprop KF) reads from ViNT's feature of
// frame t's context, frame by frame, with no recursion. It is what the filter baselines start from, so a
// learned filter that is worse than it on val is a bug to find.
//
//   z_t = output_layer(ViNT(frames t-6, t-4, t-2, t))[0:2] * disk.data.position_scale   (pixels)
#pragma once

#include <string>

#include "models/disk_model.h"
#include "src/core/config.h"
#include "src/filters/disk_sensor.h"

namespace dnd::filters {

class DiskSensorFilter : public DiskFeatureFilter {
 public:
  // `model` must have an output_layer and `config` disk.use_prediction false; throws naming what is missing.
  DiskSensorFilter(models::DiskModel model, Config config);
  std::string name() const override { return "sensor"; }

 private:
  void start(const torch::Tensor&) override {}
  Belief update(const torch::Tensor& feature) override;
  int64_t state_columns() const override { return 2; }  // mean (B, 2) pixels
};

}  // namespace dnd::filters
