#include "train/task_registry.h"

#include <fmt/format.h>

#include "models/conditional_unet1d.h"
#include "models/kitti_model.h"
#include "src/core/check.h"
#include "train/disk_task.h"
#include "train/kitti_task.h"
#include "train/toy_task.h"

namespace dnd::train {

std::unique_ptr<TrainingTask> make_training_task(const Config& config) {
  if (config.task == "disk") return std::make_unique<DiskTask>(config);
  if (config.task == "kitti") return std::make_unique<KittiTask>(config);
  if (config.task == "toy") return std::make_unique<ToyTask>(config);
  throw Error("task '" + config.task + "' has no training task (known: toy, disk, kitti)");
}

std::string describe_model(const Config& config, TrainingTask& task) {
  if (config.task == "kitti") {
    return models::kitti_parameter_report(dynamic_cast<models::KittiModelImpl&>(task.model()));
  }
  return fmt::format("parameters: {}", models::count_parameters(task.model()));
}

}  // namespace dnd::train
