// The method lists of both tasks (src/filters/disk_methods.h, kitti_methods.h): one entry per method, the
// stages each trains in, the parts each model holds, and the checkpoints written before the lists existed
// (tests/fixtures/checkpoints, one per method) still load strictly into their method's filter.
#include "tests/test_support.h"

#include <torch/torch.h>

#include <filesystem>
#include <set>
#include <string>

#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/core/rng.h"
#include "src/filters/disk_methods.h"
#include "src/filters/kitti_methods.h"

namespace fs = std::filesystem;
using Catch::Contains;

TEST_CASE("method lists: one entry per method, stages and parts as declared", "[filters]") {
  SECTION("every config value has exactly one entry, in order") {
    std::set<std::string> disk, kitti;
    for (const auto& m : dnd::filters::disk_methods()) CHECK(disk.insert(dnd::name_of(m.method)).second);
    for (const auto& m : dnd::filters::kitti_methods()) CHECK(kitti.insert(dnd::name_of(m.method)).second);
    CHECK(disk.size() == std::size(dnd::ChoiceNames<dnd::DiskMethod>::list));
    CHECK(kitti.size() == std::size(dnd::ChoiceNames<dnd::KittiMethod>::list));
    // The filters by name: every method's, then the two references.
    const auto names = dnd::filters::disk_filter_names();
    REQUIRE(names.size() == disk.size() + 2);
    CHECK(names[names.size() - 2] == "sensor");
    CHECK(names.back() == "dead_reckoning");
    CHECK(dnd::filters::disk_filter_is_reference("sensor"));
    CHECK_FALSE(dnd::filters::disk_filter_is_reference("vint"));
    CHECK(dnd::filters::kitti_filter_names().size() == kitti.size() + 2);
  }
  SECTION("labels are the paper's") {
    const auto smoke = dnd::load_config(dnd::testing::source_path("configs/kitti/smoke.yaml"),
                                        {"kitti.method=smoother", "train.stage=3"});
    CHECK(dnd::filters::kitti_method_label(smoke) == "E2E Loss, Vel");
    auto pos = smoke;
    pos.kitti.baseline.smoother_loss = dnd::SmootherLoss::kPos;
    CHECK(dnd::filters::kitti_method_label(pos) == "E2E Loss, Pos");
    CHECK(dnd::filters::disk_filter_label("backprop_kf") == "Backprop KF");
    CHECK(dnd::filters::disk_filter_label("sensor") == "Sensor alone");
    const auto disk = dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"));
    CHECK(dnd::filters::disk_method_label(disk) == "DnD (K = 4, after stage 1)");
  }
  SECTION("a method trains in its own stages only, and the error names them") {
    const auto path = dnd::testing::source_path("configs/disk/smoke.yaml");
    const std::string wo[] = {"disk.use_prediction=false", "model.vint.context_size=3"};
    const auto lstm = dnd::load_config(path, {"disk.method=lstm", wo[0], wo[1]});  // stage 1 loads ...
    CHECK_THROWS_WITH(dnd::filters::disk_stage_loss(lstm),
                      Contains("train.stage") && Contains("stage 3, got 1"));
    auto bkf = dnd::load_config(path, {"disk.method=backprop_kf", wo[0], wo[1], "train.stage=2"});
    CHECK_THROWS_WITH(dnd::filters::disk_stage_loss(bkf), Contains("stage 1, 3, got 2"));
    bkf.train.stage = 3;
    CHECK(dnd::filters::disk_stage_loss(bkf) == dnd::filters::DiskLoss::kRollout);
    const auto kitti = dnd::load_config(dnd::testing::source_path("configs/kitti/smoke.yaml"),
                                        {"kitti.method=dekf", "train.stage=1"});
    CHECK_THROWS_WITH(dnd::filters::kitti_stage_loss(kitti),
                      Contains("kitti.method dekf trains in stage 0, 3"));
  }
  SECTION("each model holds its method's parts only") {
    const auto path = dnd::testing::source_path("configs/disk/smoke.yaml");
    auto dnd_model = dnd::filters::make_disk_model(dnd::load_config(path));
    CHECK(dnd_model->update);
    CHECK_FALSE(dnd_model->output_layer);
    auto bkf = dnd::filters::make_disk_model(dnd::load_config(
        path, {"disk.method=backprop_kf", "disk.use_prediction=false", "model.vint.context_size=3"}));
    CHECK_FALSE(bkf->update);
    REQUIRE(bkf->output_layer);
    CHECK(bkf->output_layer->weight.size(0) == 5);
    CHECK(bkf->process_noise_log_std.numel() == 4);
    CHECK_FALSE(bkf->lstm);
  }
}

TEST_CASE("method lists: a checkpoint of every method written before them loads into its filter",
          "[filters]") {
  const fs::path folder = dnd::testing::source_path("tests/fixtures/checkpoints");
  int64_t files = 0;
  for (const auto& entry : fs::directory_iterator(folder)) {
    if (entry.path().extension() != ".pt") continue;
    ++files;
    const auto path = entry.path().string();
    DYNAMIC_SECTION(entry.path().filename().string()) {
      const auto checkpoint = dnd::load_checkpoint(path);
      const auto config = dnd::parse_config(checkpoint.config_yaml, path);
      const bool disk = config.task == dnd::Task::kDisk;
      // The file is named after its task and method.
      const std::string method = disk ? dnd::name_of(config.disk.method) : dnd::name_of(config.kitti.method);
      CHECK(entry.path().stem().string() == (disk ? "disk_" : "kitti_") + method);
      torch::NoGradGuard no_grad;
      if (disk) {
        const auto filter = dnd::filters::make_disk_filter(method, config, &checkpoint, false, 3);
        const int64_t size = config.disk.generator.image_size, t = filter->first_time() + 3;
        const auto frames =
            torch::randint(0, 256, {t, 2, 3, size, size}, dnd::make_cpu_generator(1), torch::kUInt8);
        const auto out =
            filter->run(frames, torch::tensor({{10.0f, 12.0f, 0.5f, -0.25f}, {20.0f, 5.0f, -0.5f, 0.5f}}));
        CHECK(out.size(0) == t);
        CHECK(torch::isfinite(out).all().item<bool>());
        // A belief where the filter states one (eval/belief_scores.h): a Kalman filter's covariance; DnD's
        // diffusion.belief_samples particles, drawn beside its estimate without changing it.
        const bool kalman = method == "piecewise_kf" || method == "backprop_kf";
        CHECK(filter->has_belief() == kalman);
        if (method == "dnd") {
          auto with_belief = config;
          with_belief.diffusion.belief_samples = 5;
          const auto believer = dnd::filters::make_disk_filter(method, with_belief, &checkpoint, false, 3);
          REQUIRE(believer->has_belief());
          const auto initial = torch::tensor({{10.0f, 12.0f, 0.5f, -0.25f}, {20.0f, 5.0f, -0.5f, 0.5f}});
          believer->reset(initial);
          dnd::filters::Belief last;
          for (int64_t i = 0; i < t; ++i) last = believer->step(frames[i]);
          REQUIRE(last.particles.defined());
          CHECK(last.particles.sizes() == torch::IntArrayRef({2, 5, 2}));
          CHECK(torch::isfinite(last.particles).all().item<bool>());
          CHECK(last.particles.std(1).min().item<float>() > 0);  // N different samples
          CHECK(dnd::testing::max_abs_diff(last.mean, out[t - 1].slice(1, 0, 2)) < 1e-4);
        }
      } else {
        const auto filter = dnd::filters::make_kitti_filter(method, config, &checkpoint, false, 3);
        const auto& d = config.kitti.data;
        const auto observations = torch::rand({4, 2, 6, d.image_height, d.image_width}) * 255;
        const auto out = filter->run(
            observations, torch::tensor({{0.0, 0.0, 0.3, 8.0, 0.1}, {5.0, -2.0, -2.0, 6.0, -0.2}}));
        CHECK(out.sizes() == torch::IntArrayRef({4, 2, 5}));
        CHECK(torch::isfinite(out).all().item<bool>());
      }
    }
  }
  CHECK(files ==
        static_cast<int64_t>(dnd::filters::disk_methods().size() + dnd::filters::kitti_methods().size()));
}
