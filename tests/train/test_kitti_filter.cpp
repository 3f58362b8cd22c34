#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>

#include "eval/kitti_eval.h"
#include "models/kitti_model.h"
#include "src/core/rng.h"
#include "src/filters/kitti_dnd_filter.h"
#include "src/filters/process_models.h"
#include "src/filters/kitti_methods.h"
#include "train/kitti_task.h"

namespace {

dnd::Config kitti_smoke_config(const std::vector<std::string>& overrides = {}) {
  return dnd::load_config(dnd::testing::source_path("configs/kitti/smoke.yaml"), overrides);
}

// A window's ground truth: T + 1 states on a straight line along x at `speed` m per sample.
torch::Tensor straight_truth(int64_t steps, double speed) {
  auto truth = torch::zeros({steps + 1, 5}, torch::kFloat64);
  for (int64_t i = 0; i <= steps; ++i) truth[i][0] = speed * static_cast<double>(i);
  return truth;
}

}  // namespace

TEST_CASE("kitti: unicycle process model, window metric and fold aggregation", "[kitti][filter]") {
  SECTION("unicycle step against the closed form, with theta wrapped across +-pi") {
    const auto state = torch::tensor({{1.0, 2.0, 0.0, 10.0, 0.5}, {0.0, 0.0, 3.1, 2.0, 1.0}}, torch::kFloat64);
    const auto next = dnd::filters::Unicycle(0.1).predict(state);
    CHECK(next[0][0].item<double>() == Approx(2.0));  // x + v dt cos 0
    CHECK(next[0][1].item<double>() == Approx(2.0));
    CHECK(next[0][2].item<double>() == Approx(0.05));
    CHECK(next[1][0].item<double>() == Approx(0.2 * std::cos(3.1)));
    CHECK(next[1][1].item<double>() == Approx(0.2 * std::sin(3.1)));
    CHECK(next[1][2].item<double>() == Approx(3.2 - 2 * M_PI));  // 3.2 rad wraps to -3.083
    CHECK(next[1][3].item<double>() == 2.0);
    CHECK(next[1][4].item<double>() == 1.0);
  }
  SECTION("a perfect estimate scores 0, a known final offset scores offset / path length") {
    const auto truth = straight_truth(99, 0.8);  // path length 99 * 0.8 = 79.2 m
    const auto perfect = dnd::eval::kitti_window_error(truth.slice(0, 1), truth);
    CHECK(perfect.translation_m == 0.0);
    CHECK(perfect.rotation_deg == 0.0);
    CHECK(perfect.path_length_m == Approx(79.2));
    auto shifted = truth.slice(0, 1).clone();
    shifted[98][1] += 1.0;           // 1 m sideways at the final step
    shifted[98][2] += M_PI / 90.0;   // 2 degrees
    shifted[10][0] += 50.0;          // errors before the final step do not count
    const auto e = dnd::eval::kitti_window_error(shifted, truth);
    CHECK(e.translation_m == Approx(1.0));
    CHECK(e.m_per_m() == Approx(1.0 / 79.2));
    CHECK(e.deg_per_m() == Approx(2.0 / 79.2));
    auto wrapped = truth.slice(0, 1).clone();
    wrapped[98][2] = 2 * M_PI - 0.01;  // the same heading up to a turn: 0.01 rad off
    CHECK(dnd::eval::kitti_window_error(wrapped, truth).rotation_deg == Approx(0.01 * 180 / M_PI));
  }
  SECTION("folds aggregate as mean +- population std / sqrt(n)") {
    std::vector<dnd::eval::KittiFoldResult> folds(3);
    const double m[] = {0.1, 0.2, 0.4}, d[] = {0.01, 0.03, 0.05};
    for (int i = 0; i < 3; ++i) {
      folds[i].fold = i;
      folds[i].methods = {{"A", m[i], d[i], 4}, {"B", 2 * m[i], 2 * d[i], 4}};
    }
    const auto rows = dnd::eval::aggregate_kitti_folds(folds);
    REQUIRE(rows.size() == 2);
    CHECK(rows[0].method == "A");
    CHECK(rows[0].m_per_m == Approx(0.7 / 3));
    // population variance of {0.1, 0.2, 0.4}: mean 0.2333, sum of squares 0.046667 / 3
    CHECK(rows[0].m_per_m_se == Approx(std::sqrt(0.0466667 / 3) / std::sqrt(3.0)).epsilon(1e-4));
    CHECK(rows[0].deg_per_m == Approx(0.03));
    CHECK(rows[0].deg_per_m_se == Approx(std::sqrt(0.0008 / 3) / std::sqrt(3.0)).epsilon(1e-4));
    CHECK(rows[1].m_per_m == Approx(1.4 / 3));
    CHECK(rows[1].folds == 3);
  }
}

TEST_CASE("kitti: sensor CNN sizes, stage-2 prior and the filters", "[kitti][filter]") {
  SECTION("the Kloss CNN at 50x150 has 3840 flat features and 532,514 parameters; SAME gives 7600") {
    dnd::KittiCnnConfig cnn;
    dnd::models::KittiSensorCnn valid(cnn, 50, 150);
    CHECK(valid->flat_features() == 3840);
    CHECK(dnd::models::count_parameters(*valid) == 532514);
    CHECK(valid->forward(torch::zeros({2, 6, 50, 150})).sizes() == torch::IntArrayRef({2, 128}));
    cnn.padding = "same";
    dnd::models::KittiSensorCnn same(cnn, 50, 150);
    CHECK(same->flat_features() == 25 * 19 * 16);
    CHECK(same->forward(torch::zeros({1, 6, 50, 150})).size(1) == 128);
  }
  const auto config = kitti_smoke_config();
  dnd::seed_torch(7);
  auto model = dnd::filters::make_kitti_model(config);
  model->set_statistics(torch::full({6}, 10.0), torch::full({6}, 50.0),
                        torch::tensor({1.0, 2.0, 0.0, 8.0, 0.0}), torch::tensor({10.0, 10.0, 1.0, 2.0, 0.2}));
  SECTION("stage-2 prior: the ground truth's prediction where chosen, the zero state elsewhere") {
    const auto previous = torch::tensor({{0.0, 0.0, 0.0, 10.0, 0.0}, {5.0, 5.0, 0.0, 10.0, 0.0}});
    const auto prior = dnd::train::teacher_forcing_prior(model, previous, torch::tensor({true, false}), 0.1);
    // row 0: unicycle -> (1, 0, 0, 10, 0), normalised ((1-1)/10, (0-2)/10, 0, (10-8)/2, 0)
    CHECK(dnd::testing::max_abs_diff(prior[0], torch::tensor({0.0, -0.2, 0.0, 1.0, 0.0})) < 1e-6);
    CHECK(prior[1].abs().max().item<double>() == 0.0);
  }
  const int64_t H = config.kitti.data.image_height, W = config.kitti.data.image_width, T = 6, B = 3;
  const auto observations = torch::rand({T, B, 6, H, W}, dnd::make_cpu_generator(3)) * 255;
  const auto initial = torch::tensor({{0.0, 0.0, 0.1, 8.0, 0.05}, {1.0, 2.0, -3.1, 5.0, -0.3},
                                      {0.0, 0.0, 0.0, 0.0, 0.0}});
  SECTION("dead reckoning integrates the initial velocities") {
    const auto filter = dnd::filters::make_kitti_filter("dead_reckoning", config, nullptr, false, 0);
    CHECK(filter->first_time() == 0);
    const auto out = filter->run(observations, initial);
    auto expected = initial.to(torch::kFloat64);
    for (int64_t t = 0; t < T; ++t) expected = dnd::filters::Unicycle(config.kitti.data.dt).predict(expected);
    CHECK(dnd::testing::max_abs_diff(out[T - 1], expected) < 1e-4);
  }
  SECTION("the sensor alone takes the velocity head's (denormalised) output") {
    dnd::filters::KittiDndFilter filter(model, config, dnd::filters::KittiVelocitySource::kSensorHead,
                                   dnd::make_cpu_generator(0));
    filter.reset(initial);
    const auto out = filter.step(observations[0]).mean;
    torch::NoGradGuard no_grad;
    model->eval();
    const auto head = model->sensor->velocities(model->encode(observations[0]));
    CHECK(dnd::testing::max_abs_diff(out.slice(1, 3, 5), head * torch::tensor({2.0, 0.2}) +
                                                             torch::tensor({8.0, 0.0})) < 1e-5);
    CHECK(dnd::testing::max_abs_diff(out.slice(1, 0, 3),
                                     dnd::filters::Unicycle(config.kitti.data.dt).predict(initial).slice(1, 0, 3)) < 1e-6);
  }
  SECTION("DnD: online step equals offline run with the same noise") {
    dnd::filters::KittiDndFilter online(model, config, dnd::filters::KittiVelocitySource::kDiffusion,
                                   dnd::make_cpu_generator(11));
    dnd::filters::KittiDndFilter offline(model, config, dnd::filters::KittiVelocitySource::kDiffusion,
                                    dnd::make_cpu_generator(11));
    online.reset(initial);
    std::vector<torch::Tensor> steps;
    for (int64_t t = 0; t < T; ++t) steps.push_back(online.step(observations[t]).mean);
    const auto run = offline.run(observations, initial);
    CHECK(dnd::testing::max_abs_diff(torch::stack(steps, 0), run) < 1e-5);
    // different noise gives different velocities (the update is stochastic)
    dnd::filters::KittiDndFilter other(model, config, dnd::filters::KittiVelocitySource::kDiffusion,
                                  dnd::make_cpu_generator(12));
    CHECK(dnd::testing::max_abs_diff(other.run(observations, initial), run) > 1e-4);
    CHECK_FALSE(online.has_belief());
    CHECK_FALSE(online.step(observations[0]).particles.defined());
  }
  SECTION("DnD with diffusion.belief_samples: N particles of (v, omega) beside an unchanged estimate") {
    auto with_belief = config;
    with_belief.diffusion.belief_samples = 6;
    dnd::filters::KittiDndFilter plain(model, config, dnd::filters::KittiVelocitySource::kDiffusion,
                                       dnd::make_cpu_generator(11));
    dnd::filters::KittiDndFilter believer(model, with_belief, dnd::filters::KittiVelocitySource::kDiffusion,
                                          dnd::make_cpu_generator(11));
    REQUIRE(believer.has_belief());
    plain.reset(initial);
    believer.reset(initial);
    for (int64_t t = 0; t < 3; ++t) {
      const auto a = plain.step(observations[t]);
      const auto b = believer.step(observations[t]);
      CHECK(dnd::testing::max_abs_diff(a.mean, b.mean) == 0.0);  // the belief's noise is its own
      REQUIRE(b.particles.sizes() == torch::IntArrayRef({B, 6, 5}));
      // The pose columns are the predicted pose (the estimate's), the velocities differ between samples.
      CHECK(dnd::testing::max_abs_diff(b.particles.slice(2, 0, 3), b.mean.slice(1, 0, 3).unsqueeze(1).expand({B, 6, 3})) ==
            0.0);
      CHECK(b.particles.slice(2, 3, 5).std(1).min().item<double>() > 0);
    }
    // evaluate_kitti_windows scores one (v, omega) Gaussian per window and step; the sensor alone has none.
    std::vector<dnd::datasets::KittiTrajectory> trajectories(1);
    auto& t = trajectories[0];
    t.frames = (torch::rand({9, 3, H, W}, dnd::make_cpu_generator(5)) * 255).to(torch::kUInt8);  // L + 1
    t.state = torch::zeros({8, 5});
    for (int64_t i = 0; i < 8; ++i) {
      t.state[i][0] = 0.8 * static_cast<double>(i);
      t.state[i][3] = 8.0;
    }
    const std::vector<dnd::datasets::KittiWindow> windows = {{0, 0, 4}, {0, 4, 4}};
    dnd::eval::BeliefScores scores;
    dnd::eval::evaluate_kitti_windows(believer, trajectories, windows, nullptr, &scores);
    CHECK(scores.steps == 2 * 3);
    CHECK(std::isfinite(scores.nll()));
    dnd::filters::KittiDndFilter sensor(model, with_belief, dnd::filters::KittiVelocitySource::kSensorHead,
                                        dnd::make_cpu_generator(0));
    dnd::eval::BeliefScores none;
    dnd::eval::evaluate_kitti_windows(sensor, trajectories, windows, nullptr, &none);
    CHECK(none.steps == 0);
  }
  SECTION("kitti.condition_on_pose false: the condition ignores the predicted pose, not the velocities") {
    dnd::seed_torch(7);
    auto no_pose = dnd::filters::make_kitti_model(kitti_smoke_config({"kitti.condition_on_pose=false"}));
    const auto feature = torch::randn({2, config.model.kitti_cnn.feature_dim});
    const auto state = torch::randn({2, 5});
    auto moved = state.clone();
    moved.slice(1, 0, 3).add_(torch::tensor({3.0, -2.0, 1.0}));  // another pose, the same (v, omega)
    CHECK(dnd::testing::max_abs_diff(no_pose->condition(feature, moved), no_pose->condition(feature, state)) ==
          0.0);
    auto faster = state.clone();
    faster.select(1, 3).add_(1.0);
    CHECK(dnd::testing::max_abs_diff(no_pose->condition(feature, faster), no_pose->condition(feature, state)) >
          0.1);
    // the paper's condition (the default) sees the pose
    CHECK(dnd::testing::max_abs_diff(model->condition(feature, moved), model->condition(feature, state)) > 0.1);
  }
  SECTION("kitti.condition_pose_offset: the condition sees the pose shifted by (x, y in m, theta in deg)") {
    dnd::seed_torch(7);
    auto plain = dnd::filters::make_kitti_model(kitti_smoke_config({}));
    dnd::seed_torch(7);
    auto shifted = dnd::filters::make_kitti_model(kitti_smoke_config({"kitti.condition_pose_offset=[100, -50, 90]"}));
    const auto statistics_std = torch::tensor({2.0f, 4.0f, 0.5f, 1.5f, 0.1f});
    for (auto* m : {&plain, &shifted}) (*m)->set_statistics(torch::zeros({6}), torch::ones({6}), torch::zeros({5}), statistics_std);
    const auto feature = torch::randn({2, config.model.kitti_cnn.feature_dim});
    const auto state = torch::randn({2, 5});
    // the offset in normalised units: 100 / 2, -50 / 4, (pi / 2) / 0.5; (v, omega) untouched
    const auto moved = state + torch::tensor({50.0f, -12.5f, static_cast<float>(M_PI), 0.0f, 0.0f});
    CHECK(dnd::testing::max_abs_diff(shifted->condition(feature, state), plain->condition(feature, moved)) < 1e-5);
    CHECK(dnd::testing::max_abs_diff(shifted->condition(feature, state), plain->condition(feature, state)) > 0.1);
    CHECK_THROWS_WITH(kitti_smoke_config({"kitti.condition_pose_offset=[1, 2]"}),
                      Catch::Contains("kitti.condition_pose_offset") && Catch::Contains("3 values"));
  }
  SECTION("kitti.prior_present_flag: 'no prior' differs from a prior at the training mean") {
    const int64_t width = config.model.kitti_cnn.feature_dim + 6;
    CHECK_THROWS_WITH(kitti_smoke_config({"kitti.prior_present_flag=true"}),
                      Catch::Contains("model.unet.global_cond_dim") && Catch::Contains(std::to_string(width)));
    auto flagged = dnd::filters::make_kitti_model(
        kitti_smoke_config({"kitti.prior_present_flag=true", "model.unet.global_cond_dim=" + std::to_string(width)}));
    const auto feature = torch::randn({2, config.model.kitti_cnn.feature_dim});
    const auto zero_prior = torch::zeros({2, 5});
    const auto absent = flagged->condition(feature, zero_prior, torch::tensor({false, false}));
    const auto present = flagged->condition(feature, zero_prior, torch::tensor({true, true}));
    CHECK(dnd::testing::max_abs_diff(absent, present) > 0.1);
    CHECK(dnd::testing::max_abs_diff(flagged->condition(feature, zero_prior), present) == 0.0);  // the filter's
    const auto mixed = flagged->condition(feature, zero_prior, torch::tensor({true, false}));
    CHECK(dnd::testing::max_abs_diff(mixed[0], present[0]) == 0.0);
    CHECK(dnd::testing::max_abs_diff(mixed[1], absent[1]) == 0.0);
  }
}
