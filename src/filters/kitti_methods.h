// The KITTI task's methods, each declared once: its name (kitti.method, src/core/config/choices.h), the
// paper's label, the model parts it owns, the loss of each training stage (0-3), whether stage 3 trains its
// sensor CNN, and how its filter is built. Training (train/kitti_task.h), evaluation, the tables and the
// benchmarks read these entries instead of comparing names. Beside the methods, the reference filters:
// "sensor" (the CNN's velocity head alone, from any checkpoint) and "dead_reckoning" (no checkpoint).
//
// Adding a method: its filter file in src/filters/ (a KittiBaselineFilter, its parts as
// models::KittiBaselineParts), its value in KittiMethod (src/core/config/choices.h), its entry in
// kitti_methods.cpp, a row in a table preset.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "models/kitti_model.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/filters/filter.h"

namespace dnd::filters {

// What a training stage optimises for a method (train/kitti_task.cpp has one function per loss).
enum class KittiLoss {
  kNone,            // the method does not train in this stage
  kSensor,          // stage 0: MSE of the CNN's velocity head against the true (v, omega)
  kDiffusion,       // teacher forcing: the diffusion loss of the update
  kDndBptt,         // through time: DnD's recursion with its K-step update
  kFilterRollout,   // through time: the filter's rollout, kitti.baseline.loss (MSE, Gaussian NLL or both)
  kMixtureRollout,  // the same with the particle mixture's NLL
  kPoseRollout,     // the rollout's pose error alone (LSTM (uni.), Yi et al.)
  kSmootherSolve,   // the smoother's Gauss-Newton solution, kitti.baseline.smoother_loss
};

// Whether stage 3 trains the sensor CNN.
enum class SensorInStage3 { kTrains, kFrozen, kAsConfigured /* train.bptt_trains_encoder */ };

using KittiFilterFactory = std::unique_ptr<Filter> (*)(models::KittiModel model, const Config& config,
                                                       uint64_t noise_seed);

struct KittiMethodSpec {
  KittiMethod method;
  const char* label;                    // its row in the paper's Table III (the smoother's loss is appended)
  models::KittiParts parts;             // what its model holds (models/kitti_model.h, kitti_baselines.h)
  std::array<KittiLoss, 4> stage_loss;  // train.stage 0, 1, 2, 3
  SensorInStage3 sensor_in_stage3;
  KittiFilterFactory make_filter;
};

// Every method, in the order of KittiMethod.
const std::vector<KittiMethodSpec>& kitti_methods();
const KittiMethodSpec& kitti_method(KittiMethod method);
// The loss of config.kitti.method in train.stage; throws ConfigError (train.stage) where it does not train
// then.
KittiLoss kitti_stage_loss(const Config& config);
// A fresh model with the parts of config.kitti.method.
models::KittiModel make_kitti_model(const Config& config);
// "dEKF", "E2E Loss, Vel", ...: the method of a config in the paper's words ("DnD" for dnd).
std::string kitti_method_label(const Config& config);

// The names make_kitti_filter accepts: every method's, then "sensor" and "dead_reckoning".
std::vector<std::string> kitti_filter_names();
// Whether filter `name` is a reference ("sensor", "dead_reckoning"), not a method.
bool kitti_filter_is_reference(const std::string& name);
// Throws dnd::Error naming the filter and config.kitti.method unless filter `name` can be built from a model
// of `config` (the table preset's check of a row's `filter:`).
void check_kitti_filter(const std::string& name, const Config& config);
// Filter `name` over `model` (its current weights; a method's filter needs a model of that kitti.method,
// "sensor" any, "dead_reckoning" none: `model` may then be null). Throws dnd::Error naming the filter and the
// model's method where they do not fit.
std::unique_ptr<Filter> make_kitti_filter(const std::string& name, models::KittiModel model,
                                          const Config& config, uint64_t noise_seed);
// The filter of config.kitti.method over `model`.
std::unique_ptr<Filter> make_kitti_filter(models::KittiModel model, const Config& config,
                                          uint64_t noise_seed);
// The same from a checkpoint (EMA weights unless `use_raw`), for `config` (its stored config, overrides
// applied).
std::unique_ptr<Filter> make_kitti_filter(const std::string& name, const Config& config,
                                          const Checkpoint* checkpoint, bool use_raw, uint64_t noise_seed);

}  // namespace dnd::filters
