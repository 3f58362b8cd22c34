#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>

#include "models/kitti_model.h"
#include "src/core/checkpoint.h"
#include "src/core/rng.h"
#include "src/filters/kalman.h"
#include "src/filters/kitti_filter_math.h"
#include "src/filters/kitti_gaussian_filters.h"
#include "src/filters/kitti_baseline_filter.h"
#include "src/filters/process_models.h"
#include "src/filters/disk_methods.h"
#include "src/filters/kitti_methods.h"

namespace {

namespace f = dnd::filters;
using dnd::testing::max_abs_diff;

const auto kF64 = torch::TensorOptions(torch::kFloat64);

// A random SPD matrix (B, D, D) with eigenvalues of order `scale`.
torch::Tensor random_covariance(int64_t batch, int64_t d, double scale) {
  const auto a = torch::randn({batch, d, d}, kF64);
  return scale * (torch::matmul(a, a.transpose(1, 2)) / d + 0.5 * torch::eye(d, kF64));
}

// H = [e4; e5] (2, 5).
torch::Tensor velocity_rows() {
  auto h = torch::zeros({2, 5}, kF64);
  h[0][3] = 1;
  h[1][4] = 1;
  return h;
}

}  // namespace

TEST_CASE("KITTI filter mathematics: Jacobian, Kalman equivalence, sigma points, wrapping, resampling, losses",
          "[filters][kitti]") {
  torch::manual_seed(3);
  SECTION("the unicycle's Jacobian equals central finite differences of the process model") {
    const double dt = 0.103, h = 1e-6;
    auto state = torch::randn({8, 5}, kF64);
    state.select(1, 2).mul_(1.5);  // headings away from the wrap at +-pi
    state.select(1, 3).mul_(8.0);
    const auto jacobian = f::unicycle_jacobian(state, dt);
    const f::Unicycle process(dt);
    for (int64_t k = 0; k < 5; ++k) {
      auto up = state.clone(), down = state.clone();
      up.select(1, k).add_(h);
      down.select(1, k).sub_(h);
      const auto column = (process.predict(up) - process.predict(down)) / (2 * h);
      INFO("column " << k);
      CHECK(max_abs_diff(jacobian.select(2, k), column) < 1e-7);
    }
  }

  SECTION("dEKF, dUKF and dMCUKF steps equal the closed-form Kalman step on a linear problem") {
    // x' = A x with A mixing the non-angle coordinates; small angles, so no wrap is involved. Every covariance
    // the filters form gets the jitter 1e-6 I (make_valid_covariance); the reference adds the same.
    const int64_t batch = 3;
    auto a = torch::eye(5, kF64);
    a[0][3] = 0.1;
    a[1][3] = 0.05;
    a[3][4] = 0.2;
    const f::StateMap linear = [a](const torch::Tensor& x) { return torch::matmul(x, a.t()); };
    auto mean = 0.1 * torch::randn({batch, 5}, kF64);
    const auto p = random_covariance(batch, 5, 1e-3);
    const auto q = random_covariance(batch, 5, 1e-3);
    const auto r = random_covariance(batch, 2, 1e-2);
    const auto z = mean.narrow(1, 3, 2) + 0.05;
    const auto jitter = 1e-6 * torch::eye(5, kF64);
    const f::Gaussian start{mean, p};
    auto reference = dnd::filters::kalman_predict(start, a, q);
    reference.covariance = reference.covariance + jitter;
    auto posterior = dnd::filters::kalman_update(reference, z, r, velocity_rows(), 1e-6).posterior;
    posterior.covariance = posterior.covariance + jitter;

    const auto ekf = f::ekf_update(f::ekf_predict(start, linear, a.unsqueeze(0).expand({batch, 5, 5}), q), z, r);
    CHECK(max_abs_diff(ekf.mean, posterior.mean) < 1e-12);
    CHECK(max_abs_diff(ekf.covariance, posterior.covariance) < 1e-12);

    const f::PointRule unscented = [](const torch::Tensor& m, const torch::Tensor& c) {
      return f::unscented_points(m, c, 1.0, 0.5, 0.0);
    };
    const auto ukf =
        f::sigma_point_update(f::sigma_point_predict(unscented(mean, p), linear, q), z, r, unscented);
    CHECK(max_abs_diff(ukf.mean, posterior.mean) < 1e-10);
    CHECK(max_abs_diff(ukf.covariance, posterior.covariance) < 1e-10);

    // Monte Carlo points are not symmetric, so the circular means of theta and omega differ from the plain
    // mean by O(sigma^3) (sigma about 0.03 rad here): 1e-5.
    auto generator = dnd::make_cpu_generator(7);
    const f::PointRule monte_carlo = [&generator](const torch::Tensor& m, const torch::Tensor& c) {
      return f::monte_carlo_points(m, c, 200, generator);
    };
    const auto mc =
        f::sigma_point_update(f::sigma_point_predict(monte_carlo(mean, p), linear, q), z, r, monte_carlo);
    CHECK(max_abs_diff(mc.mean, posterior.mean) < 1e-5);
    CHECK(max_abs_diff(mc.covariance, posterior.covariance) < 1e-5);
  }

  SECTION("unscented and Monte Carlo points reproduce the mean and covariance of a Gaussian") {
    const auto mean = torch::randn({4, 5}, kF64) * 0.5;
    const auto p = random_covariance(4, 5, 0.01);
    auto generator = dnd::make_cpu_generator(1);
    for (const auto& sp : {f::unscented_points(mean, p, 1.0, 0.5, 0.0), f::monte_carlo_points(mean, p, 50, generator)}) {
      INFO(sp.points.size(1) << " points");
      const auto wm = sp.mean_weights, wc = sp.covariance_weights;
      CHECK(wm.sum().item<double>() == Approx(1.0));
      const auto linear_mean = (sp.points * wm.view({1, -1, 1})).sum(1);
      CHECK(max_abs_diff(linear_mean, mean) < 1e-12);
      const auto d = sp.points - mean.unsqueeze(1);
      CHECK(max_abs_diff(torch::matmul((d * wc.view({1, -1, 1})).transpose(1, 2), d), p) < 1e-12);
    }
    const auto sp = f::unscented_points(mean, p, 1.0, 0.5, 0.0);
    CHECK(sp.points.size(1) == 11);
    // Kloss' setting: lambda = 0.5, all 11 weights 1/11.
    CHECK(max_abs_diff(sp.mean_weights, torch::full({11}, 1.0 / 11, kF64)) < 1e-15);
    CHECK(max_abs_diff(sp.covariance_weights, torch::full({11}, 1.0 / 11, kF64)) < 1e-15);
  }

  SECTION("angle wrapping: 359 deg against 1 deg is 2 deg, in differences, means, innovations and losses") {
    const double deg = M_PI / 180;
    const auto a = torch::tensor({{0.0, 0.0, 359 * deg, 0.0, 1 * deg}}, kF64);
    const auto b = torch::tensor({{0.0, 0.0, 1 * deg, 0.0, 359 * deg}}, kF64);
    const auto d = f::state_difference(a, b);
    CHECK(d[0][2].item<double>() == Approx(-2 * deg));
    CHECK(d[0][4].item<double>() == Approx(2 * deg));
    CHECK(f::squared_error_k_units(a, b).item<double>() == Approx(8.0));  // (-2)^2 + 2^2 deg^2
    // The circular mean of 179 deg and -179 deg is 180 deg, not 0.
    const auto points = torch::tensor({{{0.0, 0.0, 179 * deg, 0.0, 0.0}, {0.0, 0.0, -179 * deg, 0.0, 0.0}}}, kF64);
    const auto m = f::circular_mean(points, torch::full({1, 2}, 0.5, kF64));
    CHECK(std::abs(std::abs(m[0][2].item<double>()) - M_PI) < 1e-12);
    // An omega of 179 deg/s observed as -179 deg/s moves the estimate by at most 2 deg/s, across the wrap.
    const f::Gaussian prior{torch::tensor({{0.0, 0.0, 0.0, 1.0, 179 * deg}}, kF64), 0.01 * torch::eye(5, kF64).unsqueeze(0)};
    const auto z = torch::tensor({{1.0, -179 * deg}}, kF64);
    const auto posterior = f::ekf_update(prior, z, 0.01 * torch::eye(2, kF64).unsqueeze(0));
    CHECK(std::abs(std::abs(posterior.mean[0][4].item<double>()) - M_PI) < 1.01 * deg);
    // Sigma points of a heading at 179.4 deg spread across the wrap: the identity keeps mean and covariance.
    const f::Gaussian near_wrap{torch::tensor({{0.0, 0.0, M_PI - 0.01, 1.0, 0.0}}, kF64),
                                0.01 * torch::eye(5, kF64).unsqueeze(0)};
    const f::StateMap identity = [](const torch::Tensor& x) { return x; };
    const auto moved = f::sigma_point_predict(f::unscented_points(near_wrap.mean, near_wrap.covariance, 1, 0.5, 0),
                                              identity, torch::zeros({1, 5, 5}, kF64));
    CHECK(f::state_difference(moved.mean, near_wrap.mean).abs().max().item<double>() < 1e-9);
    CHECK(moved.covariance[0][2][2].item<double>() == Approx(0.01 + 1e-6));
  }

  SECTION("soft resampling keeps the weighted mean and is differentiable in the weights") {
    const int64_t n = 4000;
    const auto particles = torch::randn({2, n, 5}, kF64);
    const auto raw = torch::randn({2, n}, kF64);
    const auto log_w = raw - raw.logsumexp(1, true);
    auto generator = dnd::make_cpu_generator(11);
    const auto out = f::soft_resample({particles, log_w}, 0.05, generator);
    const auto before = (particles * log_w.exp().unsqueeze(2)).sum(1);
    const auto after = (out.particles * out.log_weights.exp().unsqueeze(2)).sum(1);
    // The resampled weighted mean is an importance-sampling estimate of the weighted mean: within three of its
    // standard errors, 3 sigma / sqrt(effective sample size) with sigma = 1 and ESS = 1 / sum w^2 (about
    // N / e = 1470 for these log-normal weights, so about 0.08).
    const double ess = (1.0 / log_w.exp().pow(2).sum(1)).min().item<double>();
    CHECK(ess > 1000);
    CHECK(max_abs_diff(before, after) < 3.0 / std::sqrt(ess));
    CHECK(out.log_weights.exp().sum(1).sub(1).abs().max().item<double>() < 1e-12);
    // d (resampled weighted mean of x) / d (log weights) by autograd against central differences with the
    // same uniform offset (the same generator seed, so the same indices).
    const auto resampled_mean = [&](const torch::Tensor& lw) {
      auto g = dnd::make_cpu_generator(11);
      const auto r = f::soft_resample({particles, lw - lw.logsumexp(1, true)}, 0.05, g);
      return (r.particles.select(2, 0) * r.log_weights.exp()).sum();
    };
    auto leaf = log_w.clone().requires_grad_(true);
    const auto grad = torch::autograd::grad({resampled_mean(leaf)}, {leaf})[0];
    for (const int64_t i : {0, 17, 1234}) {
      auto up = log_w.clone(), down = log_w.clone();
      up[0][i] += 1e-6;
      down[0][i] -= 1e-6;
      const double numeric = (resampled_mean(up) - resampled_mean(down)).item<double>() / 2e-6;
      INFO("particle " << i);
      CHECK(grad[0][i].item<double>() == Approx(numeric).margin(1e-7).epsilon(1e-4));
    }
    CHECK(grad.abs().sum().item<double>() > 0);
  }

  SECTION("the Gaussian and mixture negative log-likelihoods against their closed forms") {
    const auto truth = torch::zeros({1, 1, 5}, kF64);
    const auto estimate = torch::tensor({{{1.0, 0.0, 0.0, 0.0, 0.0}}}, kF64);
    // P = 4 I in K units (rad^2 = deg^2 / (180 / pi)^2 in the filter's units): (1 / 4 + 5 log 4 + 5 log 2 pi) / 2.
    const auto u = f::kitti_k_units(kF64);
    const auto p = torch::diag_embed(4.0 / u.pow(2)).view({1, 1, 5, 5});
    const auto nll = f::gaussian_nll_k_units(estimate, p, truth);
    CHECK(nll.item<double>() == Approx(0.5 * (0.25 + 5 * std::log(4.0) + 5 * std::log(2 * M_PI))));
    // One particle of weight 1 at the estimate, sigma 2: the same Gaussian.
    const auto mixture = f::mixture_nll_k_units(estimate.unsqueeze(2), torch::zeros({1, 1, 1}, kF64), truth, 2.0);
    CHECK(mixture.item<double>() == Approx(nll.item<double>()));
  }
}

TEST_CASE("KITTI baseline filters: every one builds from the registry and keeps the run contract",
          "[filters][kitti]") {
  const std::vector<std::string> methods{"dekf", "dukf", "dmcukf", "dpf", "lstm_dy", "lstm_uni", "smoother"};
  const int64_t steps = 6, batch = 2;
  for (const auto& method : methods) {
    DYNAMIC_SECTION(method) {
      const auto config = dnd::load_config(
          dnd::testing::source_path("configs/kitti/smoke.yaml"),
          {"kitti.method=" + method, "train.stage=3", "kitti.baseline.samples_test=32",
           "kitti.baseline.lstm_units=16", "kitti.baseline.learned_process=" + std::string(method == "dpf" ? "true" : "false")});
      dnd::seed_torch(5);
      auto model = f::make_kitti_model(config);
      model->set_statistics(torch::full({6}, 100.0), torch::full({6}, 50.0), torch::zeros({5}),
                            torch::tensor({50.0, 50.0, 1.0, 3.0, 0.2}));
      dnd::Checkpoint checkpoint;
      checkpoint.config_yaml = dnd::to_yaml(config);
      checkpoint.model = dnd::state_dict(*model);
      checkpoint.ema = checkpoint.model;
      const auto& d = config.kitti.data;
      torch::manual_seed(9);
      const auto observations = torch::rand({steps, batch, 6, d.image_height, d.image_width}) * 255;
      const auto initial = torch::tensor({{0.0, 0.0, 0.3, 8.0, 0.1}, {5.0, -2.0, -2.0, 6.0, -0.2}});

      auto filter = f::make_kitti_filter(method, config, &checkpoint, false, 21);
      CHECK(filter->name() == method);
      const auto estimates = filter->run(observations, initial);
      REQUIRE(estimates.sizes() == torch::IntArrayRef({steps, batch, 5}));
      CHECK(torch::isfinite(estimates).all().item<bool>());
      CHECK(estimates.select(2, 2).abs().max().item<double>() <= M_PI);

      // Step by step with the same noise seed: the same estimates (run only batches the sensor). The smoother's
      // step is the estimate of the window so far, so only its last one is the whole window's.
      auto stepped = f::make_kitti_filter(method, config, &checkpoint, false, 21);
      CHECK(stepped->is_smoother() == (method == "smoother"));
      stepped->reset(initial);
      for (int64_t t = 0; t < steps; ++t) {
        const auto belief = stepped->step(observations[t]);
        INFO("step " << t);
        if (!stepped->is_smoother() || t == steps - 1) CHECK(max_abs_diff(belief.mean, estimates[t]) < 1e-4);
      }

      // Causal filters ignore the future; the smoother does not (it sees the whole window).
      auto changed = observations.clone();
      changed[4].uniform_(0, 255);
      const auto again = f::make_kitti_filter(method, config, &checkpoint, false, 21)->run(changed, initial);
      if (method == "smoother") {
        CHECK(max_abs_diff(again.slice(0, 0, 4), estimates.slice(0, 0, 4)) > 0);
      } else {
        CHECK(max_abs_diff(again.slice(0, 0, 4), estimates.slice(0, 0, 4)) < 1e-6);
        CHECK(max_abs_diff(again[4], estimates[4]) > 0);
      }

      // The rollout is differentiable into the method's own parameters.
      model->train();
      auto learned = f::make_kitti_filter(method, model, config, 3);
      auto& rollout_filter = dynamic_cast<f::KittiBaselineFilter&>(*learned);
      const auto features = model->encode(observations.flatten(0, 1)).view({steps, batch, -1});
      const auto out = rollout_filter.rollout(features, initial, true);
      out.means.narrow(2, 0, 2).sum().backward();
      double gradient = 0;
      for (const auto& p : model->heads->parameters()) {
        if (p.grad().defined()) gradient += p.grad().abs().sum().item<double>();
      }
      CHECK(std::isfinite(gradient));
      CHECK(gradient > 0);

      // A checkpoint of another method is refused, naming both.
      const auto other = method == "dekf" ? std::string("dukf") : std::string("dekf");
      CHECK_THROWS_WITH(f::make_kitti_filter(other, config, &checkpoint, false, 1), Catch::Contains(method));
    }
  }
}
