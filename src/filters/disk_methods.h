// The disk task's methods, each declared once: its name (disk.method, src/core/config/choices.h), the paper's
// label, the model parts it owns, the loss of each training stage, whether its filter needs fitted
// parameters, and how its filter is built. Training (train/disk_task.h), evaluation, the tables and the
// benchmarks read these entries instead of comparing names. Beside the methods, the reference filters that
// are built from another method's checkpoint or from none: "sensor" (the sensor alone) and "dead_reckoning".
//
// Adding a method: its filter file in src/filters/ (the class, and its parts as a models::DiskParts), its
// value in DiskMethod (src/core/config/choices.h), its entry in disk_methods.cpp, a row in a table preset.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "models/disk_model.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/filters/filter.h"

namespace dnd::filters {

// What a training stage optimises for a method (train/disk_task.cpp has one function per loss).
enum class DiskLoss {
  kNone,       // the method does not train in this stage
  kDiffusion,  // teacher forcing: E|eps - eps_theta(x^(k), k, c_t)|^2 of the update
  kHeadRmse,   // teacher forcing: the RMSE of the linear head's normalised position
  kRollout,    // through time: MSE of the filter's own recursion over windows (DiskRollout, disk_sensor.h)
};

// The learned filter of a method over `model` (its current weights) and `fitted` (a checkpoint's extra).
using DiskFilterFactory = std::unique_ptr<Filter> (*)(models::DiskModel model, const Config& config,
                                                      const TensorMap& fitted, uint64_t noise_seed);

struct DiskMethodSpec {
  DiskMethod method;
  const char* label;                   // its row in the paper's Table II
  models::DiskParts parts;             // what its model holds (state-dict names in models/disk_model.h)
  std::array<DiskLoss, 3> stage_loss;  // train.stage 1, 2, 3
  // What training fits when it ends, stored in the checkpoint's extra for the filter (the Piecewise KF's R
  // and Q); null: nothing.
  TensorMap (*fit_after_training)(models::DiskModel& model, const Config& config);
  bool prediction_optional;  // runs with or without the prediction heatmap (disk.use_prediction)
  DiskFilterFactory make_filter;
};

// Every method, in the order of DiskMethod.
const std::vector<DiskMethodSpec>& disk_methods();
const DiskMethodSpec& disk_method(DiskMethod method);
// The loss of config.disk.method in train.stage; throws ConfigError (train.stage) where it does not train
// then.
DiskLoss disk_stage_loss(const Config& config);
// A fresh model with the parts of config.disk.method.
models::DiskModel make_disk_model(const Config& config);

// "DnD (K = 10, after stage 2, no pred)", "Backprop KF (after stage 3)", ...: the method of a config in the
// paper's words with what distinguishes its runs, for evaluation reports.
std::string disk_method_label(const Config& config);

// The names make_disk_filter accepts: every method's, then "sensor" and "dead_reckoning".
std::vector<std::string> disk_filter_names();
// Whether filter `name` is a reference ("sensor", "dead_reckoning"), not a method.
bool disk_filter_is_reference(const std::string& name);
// The paper's words for a filter name ("Backprop KF", "Sensor alone", ...).
std::string disk_filter_label(const std::string& name);
// Throws dnd::Error naming the filter and config.disk.method unless make_disk_filter(name, config, ...) can
// build filter `name` from a checkpoint of `config` (the table preset's check of a row's `filter:`).
void check_disk_filter(const std::string& name, const Config& config);
// Filter `name` for `config` (the checkpoint's stored config, overrides applied): a method's filter needs a
// checkpoint of that method; "sensor" one whose model has a linear head and sees the frames only (VinT (w.o.
// pred), Piecewise KF, Backprop KF); "dead_reckoning" none. `checkpoint` gives the weights (EMA unless
// `use_raw`) and fitted parameters; `noise_seed` seeds the sampling noise. Throws dnd::Error naming the
// filter and the checkpoint's method where they do not fit.
std::unique_ptr<Filter> make_disk_filter(const std::string& name, const Config& config,
                                         const Checkpoint* checkpoint, bool use_raw, uint64_t noise_seed);
// What the evaluation during training runs over `model`: the method's filter, or its sensor alone where the
// filter needs parameters fitted when training ends (the Piecewise KF's).
std::unique_ptr<Filter> make_disk_watch_filter(models::DiskModel model, const Config& config,
                                               uint64_t noise_seed);
// The filter of config.disk.method over `model` (its current weights): disk_method(...).make_filter.
std::unique_ptr<Filter> make_disk_filter(models::DiskModel model, const Config& config,
                                         const TensorMap& fitted, uint64_t noise_seed);

}  // namespace dnd::filters
