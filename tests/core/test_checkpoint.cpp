#include "tests/test_support.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "models/diffusion_update.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/core/ema.h"
#include "src/core/rng.h"

using dnd::testing::max_abs_diff;

namespace {

dnd::Config small_config() {
  return dnd::parse_config("{}", "test",
                           {"model.unet.down_dims=[16,32]", "model.unet.step_embed_dim=16",
                            "model.unet.global_cond_dim=3", "model.unet.input_dim=2"});
}

dnd::models::DiffusionUpdate make_update(const dnd::Config& c, uint64_t seed) {
  torch::manual_seed(seed);
  return dnd::models::DiffusionUpdate(c.model.unet, c.diffusion);
}

torch::Tensor fixed_output(dnd::models::DiffusionUpdate& update) {
  torch::NoGradGuard no_grad;
  update->eval();
  at::Generator g = dnd::make_cpu_generator(5);
  return update->sample(torch::linspace(-1, 1, 12).view({4, 3}), g);
}

std::vector<char> file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

}  // namespace

TEST_CASE("checkpoint: round trip, strict loading, corrupt and interrupted files", "[checkpoint]") {
  dnd::testing::ScratchDir dir("checkpoint");
  const dnd::Config config = small_config();
  auto update = make_update(config, 1);
  torch::optim::AdamW optimizer(update->parameters(), torch::optim::AdamWOptions(1e-3));
  at::Generator g = dnd::make_cpu_generator(0);
  const auto x0 = torch::rand({8, 4, 2}, g), cond = torch::randn({8, 3}, g);
  update->train();
  update->loss(x0, cond, g).backward();
  optimizer.step();
  dnd::Ema ema(config.ema, *update);

  dnd::Checkpoint c;
  c.config_yaml = dnd::to_yaml(config);
  c.step = 1;
  c.model = dnd::state_dict(*update);
  c.ema = ema.weights();
  c.optimizer = dnd::adamw_state(optimizer, *update);
  c.rng["train"] = g.get_state();
  c.extra["stats/mean"] = torch::tensor({1.5, -2.0});
  const std::string path = dir.file("ckpt/latest.pt");
  dnd::save_checkpoint(c, path);

  SECTION("save -> load -> identical outputs, optimizer state and generator") {
    const auto loaded = dnd::load_checkpoint(path);
    CHECK(loaded.format_version == dnd::kCheckpointFormatVersion);
    CHECK(loaded.step == 1);
    CHECK(loaded.config_yaml == c.config_yaml);
    CHECK(max_abs_diff(loaded.extra.at("stats/mean"), c.extra.at("stats/mean")) == 0.0);
    auto restored = make_update(dnd::parse_config(loaded.config_yaml, "checkpoint"), 99);  // other init
    CHECK(max_abs_diff(fixed_output(restored), fixed_output(update)) > 0.0);
    dnd::load_state_dict(*restored, loaded.model, path);
    CHECK(max_abs_diff(fixed_output(restored), fixed_output(update)) == 0.0);

    // The next optimiser step from the restored state equals the next step of the original.
    torch::optim::AdamW restored_opt(restored->parameters(), torch::optim::AdamWOptions(1e-3));
    dnd::load_adamw_state(restored_opt, *restored, loaded.optimizer, path);
    at::Generator g1 = dnd::make_cpu_generator(7), g2 = dnd::make_cpu_generator(7);
    for (auto* pair : {&update, &restored}) (*pair)->train();
    optimizer.zero_grad();
    update->loss(x0, cond, g1).backward();
    optimizer.step();
    restored_opt.zero_grad();
    restored->loss(x0, cond, g2).backward();
    restored_opt.step();
    CHECK(max_abs_diff(fixed_output(restored), fixed_output(update)) == 0.0);

    at::Generator resumed = dnd::make_cpu_generator(123);
    resumed.set_state(loaded.rng.at("train"));
    CHECK(max_abs_diff(torch::rand({5}, resumed), torch::rand({5}, g)) == 0.0);
  }

  SECTION("strict loading names missing, unexpected and mis-shaped weights") {
    auto weights = c.model;
    weights.erase("noise_pred_net.final_conv.1.bias");
    weights["noise_pred_net.extra.weight"] = torch::zeros({1});
    weights["noise_pred_net.final_conv.1.weight"] = torch::zeros({3, 3, 3});
    try {
      dnd::load_state_dict(*update, weights, "my_file.pt");
      FAIL("no error");
    } catch (const dnd::Error& e) {
      const std::string msg = e.what();
      CHECK_THAT(msg, Catch::Contains("my_file.pt"));
      CHECK_THAT(msg, Catch::Contains("missing 1: noise_pred_net.final_conv.1.bias"));
      CHECK_THAT(msg, Catch::Contains("unexpected 1: noise_pred_net.extra.weight"));
      CHECK_THAT(msg, Catch::Contains("wrong shape: noise_pred_net.final_conv.1.weight"));
    }
  }

  SECTION("a truncated file is a clear error naming the path") {
    const auto bytes = file_bytes(path);
    const std::string cut = dir.file("cut.pt");
    std::ofstream(cut, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 2));
    CHECK_THROWS_WITH(dnd::load_checkpoint(cut),
                      Catch::Contains("cut.pt") && Catch::Contains("truncated or corrupt"));
    std::ofstream(dir.file("empty.pt"));
    CHECK_THROWS_WITH(dnd::load_checkpoint(dir.file("empty.pt")), Catch::Contains("empty"));
    CHECK_THROWS_WITH(dnd::load_checkpoint(dir.file("absent.pt")), Catch::Contains("absent.pt"));
    dnd::save_tensor_file({{"w", torch::ones({2})}}, dir.file("plain.pt"));
    CHECK_THROWS_WITH(dnd::load_checkpoint(dir.file("plain.pt")), Catch::Contains("not a dnd checkpoint"));
    CHECK(dnd::load_tensor_file(dir.file("plain.pt"), dnd::Checksum::kRequired).at("w").sum().item<double>() == 2.0);
  }

  SECTION("crafted and bit-rotted files are errors naming the path before the unpickler reads them") {
    const auto bytes = file_bytes(path);
    const auto write_bytes = [&](const std::string& name, const std::vector<char>& b) {
      std::ofstream(dir.file(name), std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
      return dir.file(name);
    };
    // The archive comment holds the checksum: "dnd-fnv1a64:" and 16 hex digits after the 22-byte end record.
    const std::string tail(bytes.end() - 28, bytes.end());
    REQUIRE(tail.rfind("dnd-fnv1a64:", 0) == 0);
    auto flipped = bytes;
    flipped[flipped.size() / 2] = static_cast<char>(flipped[flipped.size() / 2] ^ 0x10);
    CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes("flipped.pt", flipped)),
                      Catch::Contains("flipped.pt") && Catch::Contains("checksum"));
    auto wrong_sum = bytes;
    wrong_sum[wrong_sum.size() - 1] = wrong_sum.back() == '0' ? '1' : '0';
    CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes("wrong_sum.pt", wrong_sum)), Catch::Contains("checksum"));
    // Without the comment (as torch.save writes it) the file is refused by default and read with kOptional.
    std::vector<char> plain(bytes.begin(), bytes.end() - 28);
    plain[plain.size() - 2] = 0;
    plain[plain.size() - 1] = 0;
    CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes("plain_archive.pt", plain)),
                      Catch::Contains("plain_archive.pt") && Catch::Contains("no dnd checksum") &&
                          Catch::Contains("dnd import"));
    CHECK(dnd::load_checkpoint(dir.file("plain_archive.pt"), dnd::Checksum::kOptional).step == 1);
    auto outside = plain;  // the central directory's offset (end record bytes 16-19) beyond the file
    for (int i = 16; i < 20; ++i) outside[outside.size() - 22 + static_cast<size_t>(i)] = i == 19 ? 0x7f : 0;
    CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes("outside.pt", outside)),
                      Catch::Contains("outside.pt") && Catch::Contains("outside the file"));
    auto no_end = plain;
    no_end[no_end.size() - 2] = 5;  // a comment length the file does not have
    CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes("no_end.pt", no_end)),
                      Catch::Contains("no_end.pt") && Catch::Contains("no end of its zip directory"));
    auto no_version = plain;  // the record "archive/version", renamed in its header and the directory
    const std::string version_name = "archive/version";
    for (auto it = no_version.begin();
         (it = std::search(it, no_version.end(), version_name.begin(), version_name.end())) != no_version.end();)
      *(it += static_cast<std::ptrdiff_t>(version_name.size()) - 1) = 'X';
    CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes("no_version.pt", no_version), dnd::Checksum::kOptional),
                      Catch::Contains("no_version.pt") && Catch::Contains("no version record"));
    std::vector<char> junk(4096, 'x');
    CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes("junk.pt", junk)), Catch::Contains("not a zip archive"));
    // Not regular files: a folder, a device, a pipe (which would block a reader).
    std::filesystem::create_directories(dir.file("folder.pt"));
    CHECK_THROWS_WITH(dnd::load_checkpoint(dir.file("folder.pt")), Catch::Contains("not a regular file"));
    CHECK_THROWS_WITH(dnd::load_checkpoint("/dev/zero"), Catch::Contains("/dev/zero") &&
                                                             Catch::Contains("not a regular file"));
    REQUIRE(std::system(("mkfifo '" + dir.file("pipe.pt") + "'").c_str()) == 0);
    CHECK_THROWS_WITH(dnd::load_checkpoint(dir.file("pipe.pt")), Catch::Contains("not a regular file"));
    CHECK_THROWS_WITH(dnd::load_tensor_file(dir.file("folder.pt"), dnd::Checksum::kOptional),
                      Catch::Contains("not a regular file"));

    // Pickles that crash LibTorch's unpickler (it does not check its stack) are refused at their offset: the
    // start of data.pkl overwritten, the archive otherwise intact (and, edited, without its checksum).
    const std::string pickle_start = std::string("\x80\x02" "ctorch.jit._pickle\nrestore_type_tag\n");
    const auto at = std::search(plain.begin(), plain.end(), pickle_start.begin(), pickle_start.end()) - plain.begin();
    REQUIRE(at < static_cast<std::ptrdiff_t>(plain.size()));
    const std::vector<std::pair<std::string, std::string>> crafted = {
        {std::string("\x80\x02" "ctorch._utils\n_rebuild_tensor_v2\n)R", 37),
         "at byte 36 of data.pkl: _rebuild_tensor_v2 takes (storage"},  // an empty tuple as a tensor's arguments
        {std::string("\x80\x02R", 3), "at byte 2 of data.pkl: an opcode takes a value from an empty stack"},
        {std::string("\x80\x02)Q", 4), "at byte 3 of data.pkl: a persistent id that is not a 5-tuple"},
        {std::string("\x80\x02" "ctorch._utils\n_rebuild_tensor_v3\n", 35), "global 'torch._utils._rebuild_tensor_v3'"},
        {std::string("\x80\x02" "cos\nsystem\n", 13), "global 'os.system'"},
        // BUILD only as a state dict's OrderedDict has it: on that dict, with {'_metadata': {...}}, once.
        {std::string("\x80\x02}}b", 5), "at byte 4 of data.pkl: BUILD of something other than an OrderedDict"},
        {std::string("\x80\x02" "ccollections\nOrderedDict\n)R}b", 31),
         "at byte 30 of data.pkl: BUILD's state is not {'_metadata'"},
        {std::string("\x80\x02" "ccollections\nOrderedDict\n)R)b", 31), "at byte 30 of data.pkl: BUILD's state"},
        {std::string("\x80\x02(" "ccollections\nOrderedDict\nt", 29),  // a callable in a tuple
         "at byte 28 of data.pkl: the callable 'collections.OrderedDict' inside a tuple"}};
    for (size_t i = 0; i < crafted.size(); ++i) {
      auto file = plain;
      std::copy(crafted[i].first.begin(), crafted[i].first.end(), file.begin() + at);
      const auto name = "crafted_" + std::to_string(i) + ".pt";
      CHECK_THROWS_WITH(dnd::load_checkpoint(write_bytes(name, file), dnd::Checksum::kOptional),
                        Catch::Contains(name) && Catch::Contains("unsafe or corrupt pickle") &&
                            Catch::Contains(crafted[i].second));
    }
  }

  SECTION("state dicts as Python's torch.save writes them: the OrderedDict, its _metadata, inside a dict") {
    // tests/fixtures/state_dicts/README.md: Sequential(Linear(2, 3), GroupNorm(1, 3)) with set values.
    const auto expect_model = [](const dnd::TensorMap& t, const std::string& prefix) {
      REQUIRE(t.size() == 4);
      CHECK(max_abs_diff(t.at(prefix + "0.weight"), torch::arange(6, torch::kFloat32).view({3, 2}) / 2) == 0);
      CHECK(max_abs_diff(t.at(prefix + "0.bias"), torch::tensor({-1.0f, 0.0f, 1.0f})) == 0);
      CHECK(max_abs_diff(t.at(prefix + "1.weight"), torch::full({3}, 2.0f)) == 0);
      CHECK(max_abs_diff(t.at(prefix + "1.bias"), torch::full({3}, 0.25f)) == 0);
    };
    const std::string ordered = dnd::testing::source_path("tests/fixtures/state_dicts/ordered.pt");
    const auto plain = dnd::load_foreign_file(ordered);
    CHECK_FALSE(plain.is_checkpoint);
    expect_model(plain.tensors, "");
    CHECK(plain.skipped.empty());
    CHECK(plain.groups.empty());
    expect_model(dnd::load_tensor_file(ordered, dnd::Checksum::kOptional), "");
    const auto nested = dnd::load_foreign_file(dnd::testing::source_path("tests/fixtures/state_dicts/nested.pt"));
    expect_model(nested.tensors, "model.");
    CHECK(nested.groups == std::vector<std::string>{"model"});
    auto skipped = nested.skipped;
    std::sort(skipped.begin(), skipped.end());
    CHECK(skipped == std::vector<std::string>{"epoch", "optimizer.param_groups", "version"});
    CHECK_THROWS_WITH(dnd::load_checkpoint(ordered, dnd::Checksum::kOptional),
                      Catch::Contains("not a dnd checkpoint") && Catch::Contains("dnd import"));
  }

  SECTION("non-finite weights are an error naming the file, the weights and the entry") {
    auto diverged = dnd::load_checkpoint(path);
    auto& [name, tensor] = *diverged.ema.begin();
    tensor = tensor.clone().fill_(std::nan(""));
    CHECK_THROWS_WITH(dnd::load_checkpoint_weights(*update, diverged, false, "diverged.pt"),
                      Catch::Contains("diverged.pt [ema]") && Catch::Contains(name) && Catch::Contains("NaN"));
    CHECK_NOTHROW(dnd::load_checkpoint_weights(*update, diverged, true, "diverged.pt"));  // the raw ones are finite
  }

  SECTION("an interrupted save leaves the previous checkpoint intact and no temporary behind") {
    const auto before = file_bytes(path);
    CHECK_THROWS_WITH(dnd::write_file_atomically(path,
                                                 [](std::ostream& out) {
                                                   out << "half of a new checkpoint";
                                                   throw dnd::Error("simulated interruption");
                                                 }),
                      Catch::Contains("simulated interruption"));
    CHECK(file_bytes(path) == before);
    CHECK(dnd::load_checkpoint(path).step == 1);
    int files = 0;
    for (const auto& e : std::filesystem::directory_iterator(std::filesystem::path(path).parent_path())) {
      (void)e;
      ++files;
    }
    CHECK(files == 1);
  }

  SECTION("an output path is checked before a long run writes it") {
    CHECK_NOTHROW(dnd::check_writable(dir.file("new/folder/bench.json"), "--json"));
    CHECK(std::filesystem::is_directory(dir.file("new/folder")));
    CHECK_THROWS_WITH(dnd::check_writable(dir.file("new"), "--json"), Catch::Contains("--json") && Catch::Contains("is a folder"));
    CHECK_THROWS_WITH(dnd::check_writable(path + "/under_a_file.json", "--profile"),
                      Catch::Contains("--profile") && Catch::Contains("cannot be written"));
  }
}
