// Every filter by name, so that `dnd eval`, `dnd table`, `dnd bench` and the tests build any method alike.
//
//   disk   dnd, vint, backprop_kf, piecewise_kf, lstm, transformer: the learned methods, from a checkpoint
//          whose disk.method is that name; dead_reckoning: the process model alone (no checkpoint)
//   kitti  dnd, sensor (the CNN's velocity head alone), dekf, dukf, dmcukf, dpf, lstm_dy, lstm_uni,
//          smoother: from a checkpoint whose kitti.method is that name (sensor: any); dead_reckoning
//
// Adding a method: a Filter in src/filters/, its parts in the task's model (models/disk_model.h), its
// training loss as a stage function of the task (train/), and one line in make_filter and filter_names.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "models/disk_model.h"
#include "models/kitti_model.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/filters/filter.h"

namespace dnd::filters {

// The names make_filter accepts for a task ("disk" or "kitti").
std::vector<std::string> filter_names(const std::string& task);

// Builds filter `name` for `config` (the checkpoint's stored config, overrides applied). `checkpoint`
// supplies the weights (EMA unless `use_raw`) and fitted parameters; it may be null for dead_reckoning.
// `noise_seed` seeds the sampling noise of the diffusion filters. Throws dnd::Error naming the method and
// the checkpoint where they do not fit.
std::unique_ptr<Filter> make_filter(const std::string& name, const Config& config, const Checkpoint* checkpoint,
                                    bool use_raw, uint64_t noise_seed);

// The learned disk filter of config.disk.method over `model` (its current weights) and `fitted` (the
// checkpoint's extra; piecewise_kf needs its R and Q).
std::unique_ptr<Filter> make_disk_filter(models::DiskModel model, const Config& config, const TensorMap& fitted,
                                         uint64_t noise_seed);

// The KITTI filter `name` over `model` (its current weights; kitti.method of `config` matches its model).
std::unique_ptr<Filter> make_kitti_filter(const std::string& name, models::KittiModel model, const Config& config,
                                          uint64_t noise_seed);

// "dEKF", "LSTM (dy.)", "E2E loss, Vel", ...: the baseline of a KITTI config in the paper's words ("DnD" for dnd).
std::string kitti_method_label(const Config& config);

// "DnD (K = 10, after stage 2)", "VinT (w.o. pred)", "Backprop KF", ...: the method of a disk config in the
// paper's words, for tables.
std::string disk_method_label(const Config& config);

}  // namespace dnd::filters
