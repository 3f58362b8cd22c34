#include "experiments/import_file.h"

#include <fmt/format.h>
#include <torch/nn/module.h>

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
    const std::string from = request.prefix.substr(0, equals);
    const std::string to = equals == std::string::npos ? "" : request.prefix.substr(equals + 1);
    TensorMap weights;
    for (const auto& [name, tensor] : select_prefix(file.tensors, from)) weights[to + name] = tensor;
    DND_CHECK(!weights.empty(), "'", request.input, "' has no entry whose name starts with '", from, "'");
    const auto model = task_spec(config.task).make_model(config);
    checkpoint.model = weights;
    load_checkpoint_weights(*model, checkpoint, /*use_raw=*/true, request.input);  // strict and finite
    checkpoint.config_yaml = to_yaml(config);
    checkpoint.model = state_dict(*model);  // in the model's dtypes
    checkpoint.ema = checkpoint.model;
  }
  save_checkpoint(checkpoint, request.output);
  return fmt::format("{} -> {}: {} weights, step {}, checksummed\n", request.input, request.output,
                     checkpoint.model.size(), checkpoint.step);
}

}  // namespace dnd::experiments
