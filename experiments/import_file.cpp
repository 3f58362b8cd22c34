#include "experiments/import_file.h"

#include <fmt/format.h>
#include <torch/nn/module.h>

#include <algorithm>

#include "experiments/tasks.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"

namespace dnd::experiments {

std::string import_file(const ImportRequest& request) {
  DND_CHECK(request.input != request.output, "dnd import: the output '", request.output,
            "' is the input; write the checked copy to another path");
  ForeignFile file = load_foreign_file(request.input);
  Checkpoint checkpoint;
  if (file.is_checkpoint) {
    DND_CHECK(request.config_file.empty() && request.overrides.empty() && request.prefix.empty(), "'",
              request.input, "' is a dnd checkpoint: it carries its config, so --config, overrides and --prefix "
              "do not apply");
    checkpoint = std::move(file.checkpoint);
    const Config config = parse_config(checkpoint.config_yaml, request.input + " [config]");
    const auto model = task_spec(config.task).make_model(config);
    load_checkpoint_weights(*model, checkpoint, /*use_raw=*/true, request.input);
    load_checkpoint_weights(*model, checkpoint, /*use_raw=*/false, request.input);
  } else {
    DND_CHECK(!request.config_file.empty(), "'", request.input,
              "' is a plain dict of tensors: give the config of the model it belongs to with --config CONFIG.yaml");
    const Config config = load_config(request.config_file, request.overrides);
    const size_t equals = request.prefix.find('=');
    std::string from = request.prefix.substr(0, equals);
    const std::string to = equals == std::string::npos ? "" : request.prefix.substr(equals + 1);
    const bool top_level_tensors = std::any_of(file.tensors.begin(), file.tensors.end(), [&](const auto& entry) {
      return std::none_of(file.groups.begin(), file.groups.end(),
                          [&](const std::string& group) { return entry.first.rfind(group + ".", 0) == 0; });
    });
    if (request.prefix.empty() && !top_level_tensors && !file.groups.empty()) {  // e.g. {"model": state dict}
      DND_CHECK(file.groups.size() == 1, "'", request.input, "' holds state dicts under ", list_names(file.groups),
                ": choose one with --prefix, e.g. --prefix ", file.groups.front(), ".");
      from = file.groups.front() + ".";
    }
    TensorMap weights;
    for (const auto& [name, tensor] : select_prefix(file.tensors, from)) weights[to + name] = tensor;
    DND_CHECK(!file.tensors.empty(), "'", request.input, "' holds no tensors",
              file.skipped.empty() ? "" : str_cat(" (only ", list_names(file.skipped), ")"));
    DND_CHECK(!weights.empty(), "'", request.input, "' has no tensor whose name starts with '", from, "'");
    const auto model = task_spec(config.task).make_model(config);
    checkpoint.model = weights;
    load_checkpoint_weights(*model, checkpoint, /*use_raw=*/true, request.input);  // strict and finite
    checkpoint.config_yaml = to_yaml(config);
    checkpoint.model = state_dict(*model);  // in the model's dtypes
    checkpoint.ema = checkpoint.model;
  }
  save_checkpoint(checkpoint, request.output);
  std::string notes;
  if (!file.is_checkpoint && !file.skipped.empty())
    notes = fmt::format(" ({} value(s) that are not tensors left out: {})", file.skipped.size(),
                        list_names(file.skipped));
  return fmt::format("{} -> {}: {} weights, step {}, checksummed{}\n", request.input, request.output,
                     checkpoint.model.size(), checkpoint.step, notes);
}

}  // namespace dnd::experiments
