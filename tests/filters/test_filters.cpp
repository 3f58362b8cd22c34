#include "tests/test_support.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include "models/disk_model.h"
#include "models/heatmap_fusion.h"
#include "src/core/checkpoint.h"
#include "src/core/rng.h"
#include "src/filters/disk_kalman_filter.h"
#include "src/filters/kalman.h"
#include "src/filters/process_models.h"
#include "src/filters/disk_methods.h"
#include "src/filters/kitti_methods.h"

namespace {

using dnd::testing::max_abs_diff;

// The smoke preset with `method`'s settings (the filter baselines see the frames only).
dnd::Config method_config(const std::string& method) {
  // The sensor alone reads a VinT (w.o. pred) checkpoint.
  if (method == "sensor") return method_config("vint_wo_pred");
  std::vector<std::string> overrides{"disk.method=" + (method == "vint_wo_pred" ? std::string("vint") : method)};
  if (method != "dnd" && method != "vint") {  // the frames only
    overrides.insert(overrides.end(), {"disk.use_prediction=false", "model.vint.context_size=3"});
  }
  if (method == "lstm" || method == "transformer") overrides.push_back("train.stage=3");
  return dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"), overrides);
}

// A checkpoint of a freshly initialised model of `config` (raw = EMA weights).
dnd::Checkpoint fresh_checkpoint(const dnd::Config& config) {
  dnd::seed_torch(4);
  auto model = dnd::filters::make_disk_model(config);
  dnd::Checkpoint c;
  c.config_yaml = dnd::to_yaml(config);
  c.model = dnd::state_dict(*model);
  c.ema = c.model;
  if (dnd::filters::disk_method(config.disk.method).fit_after_training) {
    c.extra = {{"measurement_covariance", torch::eye(2) * 4}, {"process_covariance", torch::eye(4) * 0.5}};
  }
  return c;
}

}  // namespace

TEST_CASE("Kalman step: a hand-computed constant-velocity case, the limits of R, the Cholesky covariance",
          "[filters][kalman]") {
  // State (p, v), A = [[1, 1], [0, 1]], Q = I, H = [1, 0], R = 1, from mean (0, 1) and P = I, observing z = 2:
  //   predict: mean (1, 1), P = A A^T + I = [[3, 1], [1, 2]]
  //   update:  S = 3 + 1 = 4, K = (3/4, 1/4), innovation 2 - 1 = 1 -> mean (1.75, 1.25),
  //            P = (I - K H) P = [[0.75, 0.25], [0.25, 1.75]] (Joseph form, same value at the optimal gain).
  const auto a = torch::tensor({{1.0, 1.0}, {0.0, 1.0}}, torch::kFloat64);
  const auto h = torch::tensor({{1.0, 0.0}}, torch::kFloat64);
  const dnd::filters::Gaussian start{torch::tensor({{0.0, 1.0}}, torch::kFloat64),
                                     torch::eye(2, torch::kFloat64).unsqueeze(0)};
  const auto predicted = dnd::filters::kalman_predict(start, a, torch::eye(2, torch::kFloat64));
  CHECK(max_abs_diff(predicted.mean, torch::tensor({{1.0, 1.0}})) < 1e-12);
  CHECK(max_abs_diff(predicted.covariance, torch::tensor({{{3.0, 1.0}, {1.0, 2.0}}})) < 1e-12);
  const auto z = torch::tensor({{2.0}}, torch::kFloat64);
  const auto updated = dnd::filters::kalman_update(predicted, z, torch::ones({1, 1}, torch::kFloat64), h);
  CHECK(max_abs_diff(updated.gain, torch::tensor({{{0.75}, {0.25}}})) < 1e-12);
  CHECK(max_abs_diff(updated.posterior.mean, torch::tensor({{1.75, 1.25}})) < 1e-12);
  CHECK(max_abs_diff(updated.posterior.covariance, torch::tensor({{{0.75, 0.25}, {0.25, 1.75}}})) < 1e-12);

  SECTION("R -> infinity keeps the prediction (dead reckoning), R -> 0 takes the observation") {
    const auto ignore = dnd::filters::kalman_update(predicted, z, torch::full({1, 1}, 1e12, torch::kFloat64), h);
    CHECK(max_abs_diff(ignore.posterior.mean, predicted.mean) < 1e-9);
    const auto trust = dnd::filters::kalman_update(predicted, z, torch::full({1, 1}, 1e-12, torch::kFloat64), h);
    CHECK(trust.posterior.mean[0][0].item<double>() == Approx(2.0).margin(1e-9));
    CHECK(trust.posterior.covariance[0][0][0].item<double>() == Approx(0.0).margin(1e-9));
  }
  SECTION("the disk's 4-d constant velocity: A moves the position by the velocity") {
    const auto state = torch::tensor({{10.0f, 20.0f, 0.5f, -1.0f}});
    CHECK(max_abs_diff(torch::matmul(state, dnd::filters::ConstantVelocity::transition_matrix().t()),
                       dnd::filters::ConstantVelocity().predict(state)) == 0.0);
    CHECK(max_abs_diff(dnd::filters::ConstantVelocity().predict(state), torch::tensor({{10.5f, 19.0f, 0.5f, -1.0f}})) ==
          0.0);
  }
  SECTION("the Cholesky parameterisation: L = [[e^l0, 0], [l1, e^l2]], R = L L^T positive definite") {
    const auto r = dnd::filters::cholesky_covariance(torch::tensor({{std::log(2.0), 3.0, std::log(0.5)}}));
    CHECK(max_abs_diff(r, torch::tensor({{{4.0, 6.0}, {6.0, 9.25}}})) < 1e-5);
    const auto raw = torch::randn({2000, 3}, dnd::make_cpu_generator(5)).to(torch::kFloat64) * 2;
    const auto many = dnd::filters::cholesky_covariance(raw);
    CHECK(max_abs_diff(many, many.transpose(1, 2)) == 0.0);
    // det = (e^l0 e^l2)^2 > 0 and trace > 0 <=> both eigenvalues of the symmetric 2x2 are positive.
    const auto det = many.select(1, 0).select(1, 0) * many.select(1, 1).select(1, 1) -
                     many.select(1, 0).select(1, 1) * many.select(1, 1).select(1, 0);
    CHECK(det.min().item<double>() > 0);
    CHECK(max_abs_diff(det, (raw.select(1, 0) + raw.select(1, 2)).mul(2).exp()) <=
          1e-9 * det.abs().max().item<double>());
  }
}

TEST_CASE("disk filters: every registered method builds, steps and keeps the run contract; sequence filters are "
          "causal",
          "[filters]") {
  const int64_t T = 12, B = 2;
  const auto smoke = method_config("dnd");
  const int64_t size = smoke.disk.generator.image_size, t0 = 6;
  const auto frames = torch::randint(0, 256, {T, B, 3, size, size}, dnd::make_cpu_generator(1), torch::kUInt8);
  const auto initial = torch::tensor({{10.0f, 12.0f, 0.5f, -0.25f}, {20.0f, 5.0f, -0.5f, 0.5f}});
  for (const auto& name : dnd::filters::disk_filter_names()) {
    DYNAMIC_SECTION(name) {
      const auto config = name == "dead_reckoning" ? smoke : method_config(name);
      const auto checkpoint = fresh_checkpoint(config);
      const auto filter = dnd::filters::make_disk_filter(name, config, name == "dead_reckoning" ? nullptr : &checkpoint,
                                                    false, 9);
      const auto twin = dnd::filters::make_disk_filter(name, config, name == "dead_reckoning" ? nullptr : &checkpoint,
                                                  false, 9);
      CHECK(filter->name() == name);
      REQUIRE(filter->first_time() == t0);
      const auto run = filter->run(frames, initial);
      REQUIRE(run.dim() == 3);
      CHECK(run.size(0) == T);
      CHECK(run.size(1) == B);
      CHECK(run.size(2) >= 2);
      // Rows before first_time() hold the initial state; the estimates after it are finite.
      CHECK(max_abs_diff(run.slice(0, 0, t0).slice(2, 0, 2), initial.slice(1, 0, 2).unsqueeze(0).expand({t0, B, 2})) ==
            0.0);
      CHECK(torch::isfinite(run).all().item<bool>());
      // `run` equals reset + one step per frame (the same noise stream for dnd).
      twin->reset(initial);
      std::vector<torch::Tensor> stepped;
      dnd::filters::Belief last;
      for (int64_t t = 0; t < T; ++t) {
        last = twin->step(frames[t]);
        stepped.push_back(last.mean);
      }
      CHECK(max_abs_diff(torch::stack(stepped, 0), run) <= 1e-5);
      if (name == "backprop_kf" || name == "piecewise_kf") {
        REQUIRE(last.covariance.defined());
        CHECK(last.covariance.sizes() == torch::IntArrayRef({B, 4, 4}));
        CHECK(max_abs_diff(last.covariance, last.covariance.transpose(1, 2)) < 1e-4);
      }
      if (name == "dead_reckoning") {
        for (int64_t t = t0; t < T; ++t) {
          CHECK(max_abs_diff(run[t].slice(1, 0, 2), initial.slice(1, 0, 2) + initial.slice(1, 2, 4) * (t - t0)) <
                1e-5);
        }
      }
      if (name == "lstm" || name == "transformer") {
        // Causal: frames after t = 8 change, the estimates up to 8 do not; later ones do.
        auto changed = frames.clone();
        changed.slice(0, 9) = torch::randint(0, 256, {T - 9, B, 3, size, size}, dnd::make_cpu_generator(2),
                                             torch::kUInt8);
        const auto other = filter->run(changed, initial);
        CHECK(max_abs_diff(other.slice(0, 0, 9), run.slice(0, 0, 9)) == 0.0);
        CHECK(max_abs_diff(other.slice(0, 9), run.slice(0, 9)) > 1e-4);
      }
    }
  }
  SECTION("make_filter names what does not fit") {
    const auto config = method_config("lstm");
    const auto checkpoint = fresh_checkpoint(config);
    CHECK_THROWS_WITH(dnd::filters::make_disk_filter("kalman", config, &checkpoint, false, 0),
                      Catch::Contains("no filter 'kalman'") && Catch::Contains("backprop_kf"));
    CHECK_THROWS_WITH(dnd::filters::make_disk_filter("transformer", config, &checkpoint, false, 0),
                      Catch::Contains("disk.method lstm"));
    CHECK_THROWS_WITH(dnd::filters::make_disk_filter("lstm", config, nullptr, false, 0), Catch::Contains("needs a checkpoint"));
    auto pkf = method_config("piecewise_kf");
    auto unfitted = fresh_checkpoint(pkf);
    unfitted.extra.clear();
    CHECK_THROWS_WITH(dnd::filters::make_disk_filter("piecewise_kf", pkf, &unfitted, false, 0),
                      Catch::Contains("measurement_covariance"));
    CHECK_THROWS_WITH(dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"), {"disk.method=lstm"}),
                      Catch::Contains("disk.use_prediction"));
    CHECK_THROWS_WITH(dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"),
                                       {"disk.use_prediction=false"}),
                      Catch::Contains("model.vint.context_size"));
  }
}

TEST_CASE("straight-through heatmap: the binary disk forward, the soft disk's gradient", "[filters][heatmap]") {
  const auto centre = torch::tensor({{12.3, 17.8}}, torch::kFloat64).requires_grad_(true);
  const auto weights = torch::rand({1, 3, 32, 32}, dnd::make_cpu_generator(3)).to(torch::kFloat64);
  const auto st = dnd::models::straight_through_heatmap(centre, 32, 3.0, 0.5);
  CHECK(max_abs_diff(st, dnd::models::binary_heatmap(centre, 32, 3.0)) == 0.0);
  const auto st_grad = torch::autograd::grad({(st * weights).sum()}, {centre})[0];
  const auto soft_grad =
      torch::autograd::grad({(dnd::models::soft_heatmap(centre, 32, 3.0, 0.5) * weights).sum()}, {centre})[0];
  CHECK(max_abs_diff(st_grad, soft_grad) < 1e-12);
  CHECK(soft_grad.abs().sum().item<double>() > 1e-3);
}

TEST_CASE("disk Kalman filters: the innovation gate and the initial velocity covariance", "[filters]") {
  SECTION("the innovation's Mahalanobis distance by hand") {
    // Prior at the origin with P = I, R = I: S = 2 I, z = (2, 0) -> d^2 = 4 / 2.
    dnd::filters::Gaussian prior{torch::zeros({1, 4}), torch::eye(4).unsqueeze(0)};
    const auto d2 = dnd::filters::innovation_distance(prior, torch::tensor({{2.0f, 0.0f}}), torch::eye(2), 0.0);
    CHECK(d2.item<float>() == Approx(2.0f));
  }
  SECTION("a gate that refuses every measurement leaves the constant-velocity prior") {
    const auto path = dnd::testing::source_path("tests/fixtures/checkpoints/disk_piecewise_kf.pt");
    const auto checkpoint = dnd::load_checkpoint(path);
    auto config = dnd::parse_config(checkpoint.config_yaml, path);
    config.disk.baseline.kf_gate = 1e-12;
    config.disk.baseline.kf_initial_velocity_std = 0.25;
    const auto filter = dnd::filters::make_disk_filter("piecewise_kf", config, &checkpoint, false, 0);
    const int64_t size = config.disk.generator.image_size, t0 = filter->first_time();
    const auto frames = torch::randint(0, 256, {t0 + 4, 1, 3, size, size}, dnd::make_cpu_generator(2), torch::kUInt8);
    const auto initial = torch::tensor({{10.0f, 12.0f, 0.5f, -0.25f}});
    filter->reset(initial);
    dnd::filters::Belief b;
    for (int64_t t = 0; t <= t0 + 3; ++t) {
      b = filter->step(frames[t]);
      if (t < t0) continue;
      const float k = static_cast<float>(t - t0);
      CHECK(b.mean[0][0].item<float>() == Approx(10.0f + 0.5f * k));
      CHECK(b.mean[0][1].item<float>() == Approx(12.0f - 0.25f * k));
    }
    // P0's velocity block is 0.25^2 I; three predictions add the fitted Q's velocity block (1e-6) only.
    CHECK(b.covariance[0][2][2].item<float>() == Approx(0.0625f + 3e-6f).epsilon(1e-4));
  }
  SECTION("the Backprop KF's learned Q starts at kf_process_std (position) and kf_process_velocity_std") {
    auto config = method_config("backprop_kf");
    config.disk.baseline.kf_process_std = 0.75;
    const auto same = dnd::filters::make_disk_model(config);  // kf_process_velocity_std < 0: the position's
    CHECK(max_abs_diff(same->process_noise_log_std, torch::full({4}, std::log(0.75))) < 1e-7);
    config.disk.baseline.kf_process_velocity_std = 0.01;
    const auto model = dnd::filters::make_disk_model(config);
    CHECK(max_abs_diff(model->process_noise_log_std,
                       torch::tensor({std::log(0.75), std::log(0.75), std::log(0.01), std::log(0.01)})) < 1e-7);
    CHECK(model->process_noise_log_std.requires_grad());
    config.disk.baseline.kf_process_velocity_std = 0;
    CHECK_THROWS_WITH(config.disk.baseline.validate(), Catch::Contains("disk.baseline.kf_process_velocity_std"));
  }
  SECTION("disk.baseline.sensor_head: the sensor's position head, R and delta from heads of their own") {
    const int64_t e = method_config("backprop_kf").model.vint.encoding_size;
    for (const std::string method : {"backprop_kf", "lstm", "transformer"}) {
      INFO(method);
      auto config = method_config(method);
      config.disk.baseline.sensor_head = true;
      const auto model = dnd::filters::make_disk_model(config);
      CHECK(model->output_layer->weight.sizes() == torch::IntArrayRef({2, e}));  // VinT (w.o. pred)'s shape
      CHECK(static_cast<bool>(model->noise_head) == (method == "backprop_kf"));
      CHECK(static_cast<bool>(model->sequence_head) == (method != "backprop_kf"));
      if (method == "lstm") CHECK(model->lstm->options.input_size() == e + 4);  // f_t, z_t, the prior
    }
    // A noise head stating R = e^-16 I: the Backprop KF's first posterior is the sensor's reading.
    auto config = method_config("backprop_kf");
    config.disk.baseline.sensor_head = true;
    config.disk.baseline.kf_initial_std = 100;
    auto checkpoint = fresh_checkpoint(config);
    for (auto* weights : {&checkpoint.model, &checkpoint.ema}) {
      (*weights)["noise_head.weight"] = torch::zeros({3, e});
      (*weights)["noise_head.bias"] = torch::tensor({-8.0f, 0.0f, -8.0f});
    }
    const auto kalman = dnd::filters::make_disk_filter("backprop_kf", config, &checkpoint, false, 0);
    const auto sensor = dnd::filters::make_disk_filter("sensor", config, &checkpoint, false, 0);
    const int64_t size = config.disk.generator.image_size, t0 = kalman->first_time();
    const auto frames = torch::randint(0, 256, {t0 + 1, 2, 3, size, size}, dnd::make_cpu_generator(5), torch::kUInt8);
    const auto initial = torch::tensor({{10.0f, 12.0f, 0.5f, -0.25f}, {30.0f, 20.0f, 0.0f, 0.1f}});
    const auto a = kalman->run(frames, initial), b = sensor->run(frames, initial);
    CHECK(max_abs_diff(a[t0].slice(1, 0, 2), b[t0].slice(1, 0, 2)) < 1e-3);
    CHECK(a[t0].slice(1, 0, 2).sub(initial.slice(1, 0, 2)).abs().max().item<float>() > 1e-2);  // not the prior
    // The sequence models start as the sensor alone (their delta head is zero) and run on from it.
    for (const std::string method : {"lstm", "transformer"}) {
      INFO(method);
      auto c = method_config(method);
      c.disk.baseline.sensor_head = true;
      const auto ck = fresh_checkpoint(c);
      const auto model_filter = dnd::filters::make_disk_filter(method, c, &ck, false, 0);
      const auto alone = dnd::filters::make_disk_filter("sensor", c, &ck, false, 0);
      const auto longer = torch::randint(0, 256, {t0 + 4, 2, 3, size, size}, dnd::make_cpu_generator(6), torch::kUInt8);
      const auto x = model_filter->run(longer, initial), y = alone->run(longer, initial);
      CHECK(max_abs_diff(x.slice(0, t0).slice(2, 0, 2), y.slice(0, t0).slice(2, 0, 2)) < 1e-4);
      CHECK(dnd::filters::disk_method_label(c).find("correcting its sensor") != std::string::npos);
    }
  }
}
