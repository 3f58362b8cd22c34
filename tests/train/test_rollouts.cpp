// One recursion per filter: what stage 3 trains through (DiskRollout::rollout, KittiDndFilter::rollout) is
// the recursion that `run` evaluates. The same window through both, without gradients and with the same
// noise, gives the same estimates; with gradients the rollout reaches the method's own parameters.
#include "tests/test_support.h"

#include <torch/torch.h>

#include <string>
#include <vector>

#include "src/core/config.h"
#include "src/core/rng.h"
#include "src/filters/disk_methods.h"
#include "src/filters/disk_sensor.h"
#include "src/filters/kitti_dnd_filter.h"
#include "src/filters/kitti_methods.h"

using dnd::testing::max_abs_diff;

TEST_CASE("rollout: each disk filter's rollout is its run, and it trains its own parts", "[filters][train]") {
  const std::vector<std::string> wo{"disk.use_prediction=false", "model.vint.context_size=3"};
  const std::vector<std::pair<std::string, std::vector<std::string>>> methods{
      {"dnd", {}},
      {"vint", {}},
      {"dnd_no_pred", {"disk.method=dnd", wo[0], wo[1]}},
      {"backprop_kf", {"disk.method=backprop_kf", wo[0], wo[1]}},
      {"lstm", {"disk.method=lstm", wo[0], wo[1]}},
      {"transformer", {"disk.method=transformer", wo[0], wo[1]}}};
  for (const auto& [name, overrides] : methods) {
    DYNAMIC_SECTION(name) {
      auto all = overrides;
      if (name == "vint") all.push_back("disk.method=vint");
      all.push_back("train.stage=3");
      const auto config = dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"), all);
      dnd::seed_torch(3);
      auto model = dnd::filters::make_disk_model(config);
      const int64_t size = config.disk.generator.image_size, T = 14;
      const auto frames =
          torch::randint(0, 256, {T, 1, 3, size, size}, dnd::make_cpu_generator(5), torch::kUInt8);
      const auto initial = torch::tensor({{12.0f, 14.0f, 0.5f, -0.25f}});
      const auto filter = dnd::filters::make_disk_filter(model, config, {}, 9);
      const int64_t t0 = filter->first_time();
      const auto run = filter->run(frames, initial);  // (T, 1, D); sets eval mode
      auto* recursion = dynamic_cast<dnd::filters::DiskRollout*>(filter.get());
      REQUIRE(recursion != nullptr);
      const dnd::filters::DiskWindows windows{frames.select(1, 0), torch::tensor({t0}), T - t0, initial};
      {
        torch::NoGradGuard no_grad;
        at::Generator noise = dnd::make_cpu_generator(9);  // the filter's own noise stream
        const auto rolled = recursion->rollout(windows, noise);
        REQUIRE(rolled.sizes() == torch::IntArrayRef({T - t0, 1, 2}));
        CHECK(max_abs_diff(rolled, run.slice(0, t0).slice(2, 0, 2)) < 1e-3);
      }
      // With gradients: the loss of the rollout reaches the method's parameters beside the encoder.
      model->train();
      at::Generator noise = dnd::make_cpu_generator(1);
      recursion->rollout(windows, noise).pow(2).mean().backward();
      double head = 0;
      for (const auto& p : model->named_parameters()) {
        if (p.key().rfind("vision_encoder.", 0) == 0 || !p.value().grad().defined()) continue;
        head += p.value().grad().abs().sum().item<double>();
      }
      CHECK(std::isfinite(head));
      CHECK(head > 0);
    }
  }
}

TEST_CASE("rollout: the KITTI DnD filter's rollout is its run", "[filters][train]") {
  const auto config =
      dnd::load_config(dnd::testing::source_path("configs/kitti/smoke.yaml"), {"train.stage=3"});
  dnd::seed_torch(7);
  auto model = dnd::filters::make_kitti_model(config);
  model->set_statistics(torch::full({6}, 10.0), torch::full({6}, 50.0),
                        torch::tensor({1.0, 2.0, 0.0, 8.0, 0.0}), torch::tensor({10.0, 10.0, 1.0, 2.0, 0.2}));
  const auto& d = config.kitti.data;
  torch::manual_seed(9);
  const auto observations = torch::rand({6, 2, 6, d.image_height, d.image_width}) * 255;
  const auto initial = torch::tensor({{0.0f, 0.0f, 0.3f, 8.0f, 0.1f}, {5.0f, -2.0f, -2.0f, 6.0f, -0.2f}});
  const auto filter = dnd::filters::make_kitti_filter(model, config, 21);
  auto* dnd_filter = dynamic_cast<dnd::filters::KittiDndFilter*>(filter.get());
  REQUIRE(dnd_filter != nullptr);
  const auto run = filter->run(observations, initial);  // sets eval mode
  torch::NoGradGuard no_grad;
  at::Generator noise = dnd::make_cpu_generator(21);
  const auto rolled = dnd_filter->rollout(observations, initial, noise);
  REQUIRE(rolled.means.sizes() == run.sizes());
  CHECK(max_abs_diff(rolled.means, run) < 1e-4);
  // The velocities of the means are the update's samples, denormalised.
  CHECK(max_abs_diff(model->denormalize_velocities(rolled.normalized_velocities), run.slice(2, 3, 5)) < 1e-4);
}
