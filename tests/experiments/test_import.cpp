// `dnd import`: a plain dict of tensors (as Python's torch.save writes it, without our checksum) and a
// checkpoint that lost its checksum come in as checksummed checkpoints; what does not fit is refused by name.
#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>
#include <fstream>
#include <iterator>
#include <vector>

#include "experiments/import_file.h"
#include "experiments/tasks.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"

using Catch::Matchers::Contains;
using dnd::testing::max_abs_diff;

namespace {

// The file as torch.save would leave it: the archive without our checksum comment (28 bytes).
void drop_checksum(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  in.close();
  REQUIRE(std::string(bytes.end() - 28, bytes.end()).rfind("dnd-fnv1a64:", 0) == 0);
  bytes.resize(bytes.size() - 28);
  bytes[bytes.size() - 2] = bytes[bytes.size() - 1] = 0;
  std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

}  // namespace

TEST_CASE("dnd import: foreign weights and unchecksummed checkpoints become checksummed checkpoints", "[import]") {
  dnd::testing::ScratchDir dir("import");
  const auto config = dnd::load_config(dnd::testing::source_path("configs/toy/default.yaml"),
                                       {"model.unet.down_dims=[8,16]", "model.unet.step_embed_dim=8"});
  const std::string config_file = dir.file("toy.yaml");
  std::ofstream(config_file) << dnd::to_yaml(config);
  torch::manual_seed(3);
  const auto trained = dnd::experiments::task_spec(config.task).make_model(config);
  const auto weights = dnd::state_dict(*trained);

  SECTION("a dict of tensors with a prefix, renamed into the model") {
    dnd::TensorMap official;
    for (const auto& [name, t] : weights) official["module." + name] = t;
    official["step_counter"] = torch::tensor(5);  // outside the prefix: ignored
    const std::string input = dir.file("official.pt");
    dnd::save_tensor_file(official, input);
    drop_checksum(input);
    CHECK_THROWS_WITH(dnd::load_tensor_file(input, dnd::Checksum::kRequired), Contains("dnd import"));

    dnd::experiments::ImportRequest request{input, dir.file("imported.pt"), config_file, {}, "module."};
    CHECK_THAT(dnd::experiments::import_file(request), Contains("checksummed"));
    const auto imported = dnd::load_checkpoint(request.output);  // the checksum is required here
    CHECK(imported.step == 0);
    CHECK(imported.config_yaml == dnd::to_yaml(config));
    REQUIRE(imported.model.size() == weights.size());
    for (const auto& [name, t] : weights) {
      CHECK(max_abs_diff(imported.model.at(name), t) == 0);
      CHECK(max_abs_diff(imported.ema.at(name), t) == 0);
    }
    // FROM=TO: the same entries under another name.
    dnd::TensorMap unet_only;
    for (const auto& [name, t] : dnd::select_prefix(weights, "noise_pred_net.")) unet_only["param/" + name] = t;
    dnd::save_tensor_file(unet_only, input);
    request.prefix = "param/=noise_pred_net.";
    dnd::experiments::import_file(request);
    CHECK(max_abs_diff(dnd::load_checkpoint(request.output).model.begin()->second, weights.begin()->second) == 0);
  }

  SECTION("what does not fit the config's model is refused, naming the entries") {
    const std::string input = dir.file("partial.pt");
    auto partial = weights;
    partial.erase(partial.begin());
    dnd::save_tensor_file(partial, input);
    dnd::experiments::ImportRequest request{input, dir.file("out.pt"), config_file, {}, ""};
    CHECK_THROWS_WITH(dnd::experiments::import_file(request), Contains("partial.pt") && Contains("missing 1"));
    request.prefix = "nothing.";
    CHECK_THROWS_WITH(dnd::experiments::import_file(request), Contains("no tensor whose name starts with 'nothing.'"));
    request.prefix.clear();
    request.config_file.clear();
    CHECK_THROWS_WITH(dnd::experiments::import_file(request), Contains("--config"));
    auto diverged = weights;
    diverged.begin()->second = diverged.begin()->second.clone().fill_(std::nanf(""));
    dnd::save_tensor_file(diverged, input);
    request.config_file = config_file;
    CHECK_THROWS_WITH(dnd::experiments::import_file(request), Contains("NaN"));
    CHECK_FALSE(std::filesystem::exists(request.output));
  }

  SECTION("a checkpoint that lost its checksum is refused by load_checkpoint and brought back by import") {
    dnd::Checkpoint c;
    c.config_yaml = dnd::to_yaml(config);
    c.step = 42;
    c.model = c.ema = weights;
    const std::string input = dir.file("resaved.pt");
    dnd::save_checkpoint(c, input);
    drop_checksum(input);
    CHECK_THROWS_WITH(dnd::load_checkpoint(input), Contains("resaved.pt") && Contains("no dnd checksum") &&
                                                       Contains("dnd import"));
    dnd::experiments::ImportRequest request{input, dir.file("back.pt"), "", {}, ""};
    dnd::experiments::import_file(request);
    const auto back = dnd::load_checkpoint(request.output);
    CHECK(back.step == 42);
    CHECK(max_abs_diff(back.model.begin()->second, weights.begin()->second) == 0);
    request.config_file = config_file;  // a checkpoint carries its own config
    CHECK_THROWS_WITH(dnd::experiments::import_file(request), Contains("carries its config"));
  }
}
