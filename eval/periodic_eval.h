// The evaluation during training (config.train.eval_every) of the disk and KITTI tasks, for watching a run:
// the EMA weights on at most train.eval_max held-out trajectories (disk: of the val split where the
// generator writes one, else of test; RMSE in pixels, all frames and visible / occluded ones) or windows of
// the fold's validation sequences (kitti, none without kitti.data.val_sequences: m/m and deg/m of the
// method, or of the sensor alone in stage 0), the same
// ones and the same noise every time, so that the rows of a run are comparable. Nothing is selected by it.
#pragma once

#include <string>

#include "src/core/config.h"
#include "train/trainer.h"

namespace dnd::eval {

// The disk split those evaluations use: "val" when disk.generator.validation_sequences > 0, else "test".
std::string disk_watch_split(const Config& config);

// The evaluations during training of each task (above); empty when train.eval_every is 0 (and for KITTI
// without validation sequences).
train::PeriodicEvaluation disk_periodic_evaluation(const Config& config);
train::PeriodicEvaluation kitti_periodic_evaluation(const Config& config);

// train::run_training with `periodic` and `final_evaluation`, then the run's training curves (loss, learning rate and the periodic
// evaluation's metrics) as RUN_DIR/training.{gp,png} (eval/plots.h). What every front end trains with.
train::TrainOutcome train_with_evaluations(const Config& config, train::TrainingTask& task,
                                           const train::PeriodicEvaluation& periodic,
                                           const train::FinalEvaluation& final_evaluation,
                                           int64_t max_steps_this_call, bool quiet);

}  // namespace dnd::eval
