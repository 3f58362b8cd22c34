// Every training task by config.task, so that `dnd train`, `dnd table` and `dnd crossval` build them alike.
//   toy    the update step alone on a bimodal conditional distribution (train/toy_task.h)
//   disk   every method of the disk table (train/disk_task.h)
//   kitti  stages 0-3 of the KITTI filter (train/kitti_task.h)
// Adding a task: its TrainingTask in train/, one line in make_training_task, its name in Config's `task`
// choice, and its evaluation in eval/evaluate.h.
#pragma once

#include <memory>
#include <string>

#include "train/trainer.h"

namespace dnd::train {

// Builds the task of config.task (seeds, model, data). Throws dnd::Error for an unknown task.
std::unique_ptr<TrainingTask> make_training_task(const Config& config);

// A one-line description of the task's model for the start of a run, e.g. its parameter counts.
std::string describe_model(const Config& config, TrainingTask& task);

}  // namespace dnd::train
