// Self-describing checkpoints and weight import.
//
// A checkpoint file is one `torch::pickle_save` dict (Python reads it with `torch.load`):
//   format          "dnd-checkpoint"
//   format_version  int (kCheckpointFormatVersion)
//   config          the resolved YAML config the run was started with
//   step            optimiser steps done
//   model, ema      {state-dict name: tensor}: raw and EMA weights (parameters and buffers)
//   optimizer       {"<param name>/exp_avg" | "/exp_avg_sq" | "/step": tensor}: AdamW state
//   rng             {name: uint8 state tensor}: generator states
//   extra           {name: tensor}: anything else a task stores (e.g. normalisation statistics)
// Writes are atomic: the bytes go to a temporary file beside the target, which is then renamed over it.
#pragma once

#include <torch/nn/module.h>
#include <torch/optim/adamw.h>

#include <cstdint>
#include <functional>
#include <iosfwd>
#include <map>
#include <string>
#include <vector>

#include "src/core/atomic_file.h"

namespace dnd {

using TensorMap = std::map<std::string, torch::Tensor>;

constexpr int64_t kCheckpointFormatVersion = 1;
constexpr int64_t kMaxCheckpointStep = int64_t{1} << 40;  // a bound on `step` read from a file

// Files this project writes carry a checksum (src/core/torch_archive.h) and are read with kRequired; a file
// from Python's torch.save has none and is read with kOptional (golden tensors, `dnd import`).
enum class Checksum { kRequired, kOptional };

struct Checkpoint {
  int64_t format_version = kCheckpointFormatVersion;
  std::string config_yaml;
  int64_t step = 0;
  TensorMap model;
  TensorMap ema;
  TensorMap optimizer;
  TensorMap rng;
  TensorMap extra;
};

// Writes `checkpoint` to `path` atomically (creating the folder). A failure leaves any previous file intact.
void save_checkpoint(const Checkpoint& checkpoint, const std::string& path);

// Reads a checkpoint. Before anything is unpickled the file is checked (src/core/torch_archive.h); a missing,
// truncated, unchecksummed (with kRequired: the message names `dnd import`), unsafe, foreign or newer-format file
// throws dnd::Error naming the path, and so does every field of the wrong type or outside its range.
Checkpoint load_checkpoint(const std::string& path, Checksum checksum = Checksum::kRequired);

// A file from outside (read with Checksum::kOptional, checked as above): a dnd checkpoint (`is_checkpoint`,
// e.g. one saved again by Python) or a dict of tensors (Python's `torch.save(model.state_dict(), f)`, the
// OrderedDict included, or a dict holding state dicts, e.g. {"model": ..., "epoch": 3}). `dnd import` reads
// these.
struct ForeignFile {
  bool is_checkpoint = false;
  Checkpoint checkpoint;
  TensorMap tensors;                  // every tensor, nested dicts' keys joined by '.' ("model.fc.weight")
  std::vector<std::string> skipped;   // the names of values that are not tensors ("epoch")
  std::vector<std::string> groups;    // top-level keys whose value is a dict holding tensors ("model")
};
ForeignFile load_foreign_file(const std::string& path);

// Every parameter and buffer of `module` by its dotted state-dict name (detached, sharing storage).
TensorMap state_dict(const torch::nn::Module& module);

// Copies `weights` into `module`. Strict: names missing from `weights`, names `module` lacks and shape
// mismatches are all listed in one dnd::Error that starts with `source` (e.g. the file name).
void load_state_dict(torch::nn::Module& module, const TensorMap& weights, const std::string& source);

// The weights a checkpoint is evaluated with, loaded strictly into `module`: the EMA weights, or the raw ones
// with `use_raw`. Non-finite weights are an error; errors name `path`, which weights and the entry.
void load_checkpoint_weights(torch::nn::Module& module, const Checkpoint& checkpoint, bool use_raw,
                             const std::string& path);

// Reads a file written by Python's `torch.save(dict_of_tensors, f)` (e.g. `torch.save(model.state_dict(), f)`;
// with kOptional) or by `save_tensor_file`, checked as checkpoints are. Values that are not tensors are an
// error.
TensorMap load_tensor_file(const std::string& path, Checksum checksum);
void save_tensor_file(const TensorMap& tensors, const std::string& path);

// The entries whose key starts with `prefix`, with the prefix removed (e.g. "param/" of the golden files,
// "noise_pred_net." of an official DnD state dict).
TensorMap select_prefix(const TensorMap& tensors, const std::string& prefix);

// AdamW per-parameter state keyed by parameter name, and its restoration. The optimiser must have been built
// over `module.parameters()` with the options of the saved run (LibTorch does not restore options).
TensorMap adamw_state(const torch::optim::AdamW& optimizer, const torch::nn::Module& module);
void load_adamw_state(torch::optim::AdamW& optimizer, const torch::nn::Module& module, const TensorMap& state,
                      const std::string& source);

}  // namespace dnd
