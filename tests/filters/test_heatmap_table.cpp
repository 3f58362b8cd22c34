#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <vector>

#include "datasets/disk_dataset.h"
#include "models/disk_model.h"
#include "src/core/checkpoint.h"
#include "src/core/rng.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/disk_dnd_filter.h"
#include "src/filters/disk_methods.h"
#include "src/filters/heatmap_token_table.h"

TEST_CASE("heatmap token table: every heatmap's token, exact look-ups, the same filter, rebuilt when stale",
          "[filters][heatmap]") {
  namespace f = dnd::filters;
  using dnd::testing::max_abs_diff;
  const auto config = dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"));
  dnd::seed_torch(2);
  auto model = dnd::filters::make_disk_model(config);
  model->eval();
  torch::NoGradGuard no_grad;
  const auto table = f::HeatmapTokenTable::build(model, config, 64);
  const int64_t size = config.disk.generator.image_size, side = size + 2 * 3;  // radius 3
  CHECK(table.images() == side * side + 1);
  CHECK(table.build_seconds() > 0);
  const auto encode = [&](const torch::Tensor& priors) {
    return model->vision_encoder->encode_images(dnd::datasets::normalize_images(
        f::prior_heatmap(config, priors, f::HeatmapKind::kBinary), config.disk.data));
  };

  SECTION("a look-up equals encoding the heatmap, inside, at the edges and outside the image") {
    // Rounding as the heatmap rounds (2.5 -> 2, 3.5 -> 4), the last centres that still draw a pixel (x = -3, 34),
    // the first that draw none (-4, 35, far away): all must match the encoder to float rounding.
    const auto priors = torch::tensor({{10.2f, 20.7f}, {2.5f, 3.5f}, {-3.0f, 16.0f}, {34.0f, 16.0f}, {-4.0f, 10.0f},
                                       {35.4f, 5.0f}, {-500.0f, 1e4f}, {0.0f, 31.0f}});
    const auto direct = encode(priors);
    const auto looked_up = table.lookup(priors);
    // Batches of 64 and of 8 sum in other orders: 1e-5 of the tokens' scale.
    CHECK(max_abs_diff(looked_up, direct) < 1e-5 * (1 + direct.abs().max().item<double>()));
    // The empty heatmaps share one row; a drawn edge pixel is not empty.
    CHECK(max_abs_diff(looked_up[4], looked_up[6]) == 0.0);
    CHECK(max_abs_diff(looked_up[2], looked_up[4]) > 1e-4);
  }

  SECTION("the filter with the table gives the estimates of the filter without it") {
    const int64_t steps = 12, batch = 3;
    torch::manual_seed(8);
    const auto frames = torch::randint(0, 256, {steps, batch, 3, size, size}, torch::kUInt8);
    const auto initial = torch::tensor({{16.0f, 16.0f, 0.4f, -0.3f}, {3.0f, 28.0f, -0.5f, 0.5f}, {30.0f, 2.0f, 0.0f, 0.0f}});
    f::DiskDndFilter plain(model, config, dnd::make_cpu_generator(5));
    f::DiskDndFilter tabled(model, config, dnd::make_cpu_generator(5));
    tabled.use_heatmap_table(std::make_shared<f::HeatmapTokenTable>(table));
    const auto a = plain.run(frames, initial), b = tabled.run(frames, initial);
    // The same noise, tokens equal to 1e-6: the estimates agree to 1e-3 px (the U-Net's K steps amplify the
    // token's rounding difference by at most a few hundred).
    CHECK(max_abs_diff(a, b) < 1e-3);
    CHECK(tabled.heatmaps_encoded() == 0);
    CHECK(plain.heatmaps_encoded() == batch * (steps - plain.first_time()));
  }

  SECTION("stored beside the checkpoint, reused while the weights and settings hold, rebuilt when they change") {
    dnd::testing::ScratchDir dir("heatmap_table");
    const auto path = f::HeatmapTokenTable::path_beside(dir.file("latest.pt"));
    bool rebuilt = false;
    f::HeatmapTokenTable::load_or_build(model, config, path, &rebuilt);
    CHECK(rebuilt);
    REQUIRE(std::filesystem::exists(path));
    const auto again = f::HeatmapTokenTable::load_or_build(model, config, path, &rebuilt);
    CHECK_FALSE(rebuilt);
    CHECK(max_abs_diff(again.lookup(torch::tensor({{7.0f, 9.0f}})), table.lookup(torch::tensor({{7.0f, 9.0f}}))) == 0);
    // Another radius: another set of heatmaps.
    auto wider = config;
    wider.disk.data.heatmap_radius = 4.0;
    CHECK(f::HeatmapTokenTable::key(model, wider) != f::HeatmapTokenTable::key(model, config));
    const auto widened = f::HeatmapTokenTable::load_or_build(model, wider, path, &rebuilt);
    CHECK(rebuilt);
    CHECK(widened.images() == (size + 8) * (size + 8) + 1);
    // Other encoder weights: rebuilt, and its tokens are the new encoder's.
    for (auto& p : model->vision_encoder->image_encoder_parameters()) p.add_(0.01);
    const auto retrained = f::HeatmapTokenTable::load_or_build(model, wider, path, &rebuilt);
    CHECK(rebuilt);
    const auto prior = torch::tensor({{12.0f, 12.0f}});
    auto wider_encode = model->vision_encoder->encode_images(dnd::datasets::normalize_images(
        f::prior_heatmap(wider, prior, f::HeatmapKind::kBinary), wider.disk.data));
    CHECK(max_abs_diff(retrained.lookup(prior), wider_encode) < 1e-5);
    // A corrupt file is rebuilt, not used.
    std::ofstream(path, std::ios::trunc) << "not a table";
    f::HeatmapTokenTable::load_or_build(model, wider, path, &rebuilt);
    CHECK(rebuilt);
    // A file with the right key but tokens of zeros, rows shifted by one or a NaN is rebuilt too: a few rows
    // are encoded again and compared. So is one without the checksum.
    const auto stored = dnd::load_tensor_file(path, dnd::Checksum::kRequired);
    const auto& tokens = stored.at("tokens");
    const std::vector<std::pair<std::string, torch::Tensor>> damaged = {
        {"zeros", torch::zeros_like(tokens)},
        {"shifted", torch::roll(tokens, 1, 0)},
        {"nan", tokens.clone().index_put_({5, 0}, std::nanf(""))}};
    for (const auto& [what, bad] : damaged) {
      auto file = stored;
      file["tokens"] = bad;
      dnd::save_tensor_file(file, path);
      const auto loaded = f::HeatmapTokenTable::load_or_build(model, wider, path, &rebuilt);
      INFO(what);
      CHECK(rebuilt);
      CHECK(max_abs_diff(loaded.lookup(prior), wider_encode) < 1e-5);
    }
    {  // the checksum comment (28 bytes) cut and its length zeroed: the archive torch.save would write
      std::ifstream in(path, std::ios::binary);
      std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
      bytes.resize(bytes.size() - 28);
      bytes[bytes.size() - 2] = bytes[bytes.size() - 1] = 0;
      std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    }
    f::HeatmapTokenTable::load_or_build(model, wider, path, &rebuilt);
    CHECK(rebuilt);
  }
}
