// The evaluation during training (config.train.eval_every) of the disk and KITTI tasks, for watching a run:
// the EMA weights on at most train.eval_max test trajectories (disk: RMSE in pixels, all frames and
// visible / occluded ones) or held-out windows (kitti: m/m and deg/m of DnD, or of the sensor alone in
// stage 0), the same ones and the same noise every time, so that the rows of a run are comparable. Nothing
// is selected by it; the test sets are the only held-out data these tasks have.
#pragma once

#include "src/core/config.h"
#include "train/trainer.h"

namespace dnd::eval {

// Empty (no evaluation during training) for the toy task or when train.eval_every is 0.
train::PeriodicEvaluation make_periodic_evaluation(const Config& config);

}  // namespace dnd::eval
