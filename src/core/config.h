// Typed configuration, one header per topic in src/core/config/. Every number the paper or the reference
// fixes is a named field, with the reference value as its default; the YAML files in configs/ state only
// what differs.
//
// Each struct lists its fields once, in `visit`, with the one text that documents each (`dnd config show
// --docs` prints it); the YAML reader, the writer and the command-line overrides all walk that list, so a
// field cannot be readable but not printable. Each struct's `validate()` sits beside its `visit`.
//
// Resolution order for `load_config(FILE, OVERRIDES)`:
//   1. FILE is read; if it has `extends: OTHER.yaml` (relative to FILE's folder), OTHER is resolved first
//      (recursively) and FILE's keys are merged over it: maps merge key by key, everything else replaces.
//   2. Each override `key.path=value` (value in YAML syntax, e.g. `model.unet.down_dims=[32,64]`) is set.
//   3. The tree is parsed into `Config`: unknown keys and wrong types throw ConfigError naming the path.
//   4. `validate` rejects impossible combinations (e.g. a horizon the U-Net cannot halve).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "src/core/config/choices.h"
#include "src/core/config/diffusion_config.h"
#include "src/core/config/disk_config.h"
#include "src/core/config/kitti_config.h"
#include "src/core/config/model_config.h"
#include "src/core/config/runtime_config.h"
#include "src/core/config/toy_config.h"

namespace dnd {

struct Config {
  std::string name = "default";
  Task task = Task::kToy;
  uint64_t seed = 0;
  RuntimeConfig runtime;
  ModelConfig model;
  DiffusionConfig diffusion;
  EmaConfig ema;
  OptimConfig optim;
  TrainConfig train;
  ToyConfig toy;
  DiskConfig disk;
  KittiConfig kitti;

  template <class V>
  void visit(V& v) {
    v.field("name", name, "run name");
    v.choice("task", task, "what is trained");
    v.field("seed", seed, "the one seed that drives initialisation, data and sampling");
    v.section("runtime", runtime);
    v.section("model", model);
    v.section("diffusion", diffusion);
    v.section("ema", ema);
    v.section("optim", optim);
    v.section("train", train);
    v.section("toy", toy);
    v.section("disk", disk);
    v.section("kitti", kitti);
  }
};

// Resolves FILE (with `extends`) and OVERRIDES, parses and validates. Throws ConfigError.
Config load_config(const std::string& path, const std::vector<std::string>& overrides = {});

// The same from YAML text; `origin` names the text in errors, `base_dir` resolves `extends`.
Config parse_config(const std::string& yaml_text, const std::string& origin,
                    const std::vector<std::string>& overrides = {}, const std::string& base_dir = ".");

// Throws ConfigError naming the first impossible value or combination: each section's validate(), then the
// checks that span sections (e.g. a horizon the U-Net cannot halve).
void validate(const Config& config);

// Throws dnd::Error "<what> is a checkpoint of task T, not <task>" unless config.task is `task`.
void require_task(const Config& config, Task task, const std::string& what);

// The resolved config as YAML (with one comment per field when `with_docs`); parse_config(to_yaml(c))
// gives back c.
std::string to_yaml(const Config& config, bool with_docs = false);

}  // namespace dnd
