#include "tests/test_support.h"

#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <thread>
#include <utility>
#include <vector>

#include "models/conditional_unet1d.h"
#include "models/diffusion_update.h"
#include "models/fast/unet_inference.h"
#include "src/core/checkpoint.h"
#include "src/core/core_team.h"
#include "src/core/rng.h"

using dnd::testing::max_abs_diff;

namespace {

int64_t meta_int(const dnd::TensorMap& golden, const std::string& name) {
  return golden.at("meta/" + name).item<int64_t>();
}

// The U-Net the golden file was made with, from its meta/ entries.
dnd::UnetConfig golden_unet_config(const dnd::TensorMap& golden) {
  dnd::UnetConfig c;
  c.input_dim = meta_int(golden, "input_dim");
  c.global_cond_dim = meta_int(golden, "global_cond_dim");
  c.step_embed_dim = meta_int(golden, "diffusion_step_embed_dim");
  const auto dims = golden.at("meta/down_dims").to(torch::kInt64).contiguous();
  c.down_dims.assign(dims.data_ptr<int64_t>(), dims.data_ptr<int64_t>() + dims.numel());
  c.kernel_size = meta_int(golden, "kernel_size");
  c.n_groups = meta_int(golden, "n_groups");
  c.cond_predict_scale = meta_int(golden, "cond_predict_scale") != 0;
  return c;
}

}  // namespace

TEST_CASE("ConditionalUnet1D equals the official implementation (golden unet_3l.pt)", "[unet][golden]") {
  const std::string path = dnd::testing::golden_file_or_skip("unet_3l.pt");
  if (path.empty()) return;
  const dnd::TensorMap golden = dnd::load_tensor_file(path, dnd::Checksum::kOptional);
  REQUIRE(dnd::testing::golden_has(golden,
                                   {"meta/input_dim", "meta/global_cond_dim", "meta/diffusion_step_embed_dim",
                                    "meta/down_dims", "meta/kernel_size", "meta/n_groups",
                                    "meta/cond_predict_scale", "meta/total_params", "input/sample",
                                    "input/global_cond"},
                                   "unet golden"));
  const auto config = golden_unet_config(golden);
  dnd::models::ConditionalUnet1D unet(config);
  unet->eval();
  torch::NoGradGuard no_grad;

  const auto weights = dnd::select_prefix(golden, "param/");
  CHECK(dnd::models::count_parameters(*unet) == meta_int(golden, "total_params"));
  REQUIRE(weights.size() == dnd::state_dict(*unet).size());
  dnd::load_state_dict(*unet, weights, path);

  const auto& sample = golden.at("input/sample");
  const auto& cond = golden.at("input/global_cond");

  SECTION("tensor timestep") {
    if (!dnd::testing::golden_has(golden, {"input/timestep", "output/out"}, "tensor timestep")) return;
    CHECK(max_abs_diff(unet->forward(sample, golden.at("input/timestep"), cond), golden.at("output/out")) <=
          1e-5);
  }
  SECTION("scalar timestep broadcast to the batch") {
    if (!dnd::testing::golden_has(golden, {"input/timestep_scalar", "output/out_t_scalar"}, "scalar timestep"))
      return;
    const auto out = unet->forward(sample, golden.at("input/timestep_scalar"), cond);
    CHECK(max_abs_diff(out, golden.at("output/out_t_scalar")) <= 1e-5);
  }
  SECTION("perturbed norm and bias weights") {
    if (!dnd::testing::golden_has_prefix(golden, "param_pert/", "perturbed weights") ||
        !dnd::testing::golden_has(golden, {"input/timestep", "output/out_pert"}, "perturbed weights"))
      return;
    auto perturbed = weights;
    const auto pert = dnd::select_prefix(golden, "param_pert/");
    for (const auto& [name, t] : pert) perturbed.at(name) = t;
    dnd::load_state_dict(*unet, perturbed, path + " [param_pert]");
    CHECK(max_abs_diff(unet->forward(sample, golden.at("input/timestep"), cond),
                       golden.at("output/out_pert")) <= 1e-5);
  }
  SECTION("the inference snapshot (UnetInference) predicts the same noise, per row and batched") {
    if (!dnd::testing::golden_has(golden,
                                  {"input/timestep", "output/out", "input/timestep_scalar", "output/out_t_scalar"},
                                  "UnetInference"))
      return;
    const auto timesteps = golden.at("input/timestep");
    const int64_t scalar_step = golden.at("input/timestep_scalar").item<int64_t>();
    // The snapshot precomputes the step embeddings of steps 0..K-1: K covers every step the file uses.
    const int64_t steps = 1 + std::max(timesteps.max().item<int64_t>(), scalar_step);
    const dnd::models::UnetInference frozen(*unet, sample.size(1), steps);
    const auto expected = golden.at("output/out");
    for (int64_t b = 0; b < sample.size(0); ++b) {  // batch 1: matrix-vector products
      const auto row = frozen.forward(sample.narrow(0, b, 1), timesteps[b].item<int64_t>(),
                                      frozen.condition(cond.narrow(0, b, 1)));
      CHECK(max_abs_diff(row, expected.narrow(0, b, 1)) <= 1e-5);
    }
    const auto batched = frozen.forward(sample, scalar_step, frozen.condition(cond));  // matrix products
    CHECK(max_abs_diff(batched, golden.at("output/out_t_scalar")) <= 1e-5);
  }
  SECTION("the same weights load into DiffusionUpdate under the official 'noise_pred_net.' prefix") {
    if (!dnd::testing::golden_has(golden, {"input/timestep", "output/out"}, "DiffusionUpdate")) return;
    dnd::DiffusionConfig diffusion;
    dnd::models::DiffusionUpdate update(config, diffusion);
    dnd::TensorMap prefixed;
    for (const auto& [name, t] : weights) prefixed["noise_pred_net." + name] = t;
    dnd::load_state_dict(*update, prefixed, path);
    update->eval();
    CHECK(max_abs_diff(update->unet->forward(sample, golden.at("input/timestep"), cond),
                       golden.at("output/out")) <= 1e-5);
  }
}

namespace {

// The disk presets' U-Net (three levels, bias FiLM, kernel 3, a 32-wide condition) and a two-level one with
// FiLM scale, kernel 5 and a 3-D state.
std::pair<dnd::UnetConfig, dnd::UnetConfig> disk_and_scaled_unets() {
  dnd::UnetConfig disk;
  disk.global_cond_dim = 32;
  dnd::UnetConfig scaled = disk;
  scaled.down_dims = {16, 32};
  scaled.kernel_size = 5;
  scaled.cond_predict_scale = true;
  scaled.input_dim = 3;
  return {disk, scaled};
}

}  // namespace

TEST_CASE("ConditionalUnet1D options: shapes, scale FiLM, two levels, errors", "[unet]") {
  torch::NoGradGuard no_grad;
  SECTION("2-level U-Net with FiLM scale keeps (B, H, D)") {
    dnd::UnetConfig c;
    c.input_dim = 5;
    c.global_cond_dim = 133;
    c.down_dims = {64, 128};
    c.cond_predict_scale = true;
    dnd::models::ConditionalUnet1D unet(c);
    const auto out = unet->forward(torch::randn({3, 2, 5}), torch::tensor({0, 1, 2}), torch::randn({3, 133}));
    CHECK(out.sizes() == torch::IntArrayRef({3, 2, 5}));
  }
  SECTION("KITTI-sized U-Nets have the paper's parameter counts (3.6M for 3L, 1.3-1.4M for 2L)") {
    dnd::UnetConfig c;
    c.input_dim = 2;
    c.global_cond_dim = 133;  // 128-d CNN feature + 5-d predicted state
    const int64_t three = dnd::models::count_parameters(*dnd::models::ConditionalUnet1D(c));
    c.down_dims = {64, 128};
    const int64_t two = dnd::models::count_parameters(*dnd::models::ConditionalUnet1D(c));
    CHECK(three > 3600000);
    CHECK(three < 3650000);
    CHECK(two > 1380000);
    CHECK(two < 1395000);
  }
  SECTION("UnetInference equals the module: scale FiLM, two levels, long horizons, sampling") {
    dnd::UnetConfig c;
    c.global_cond_dim = 24;
    c.step_embed_dim = 16;
    c.down_dims = {16, 32};
    c.kernel_size = 5;
    c.cond_predict_scale = true;
    dnd::models::ConditionalUnet1D unet(c);
    for (auto& p : unet->parameters()) p.add_(0.1 * torch::randn_like(p));  // GroupNorm not at 1 and 0
    const int64_t steps = 6;
    for (const int64_t horizon : {2, 8, 64}) {  // 64: the layers of level 0 run as convolutions
      const dnd::models::UnetInference frozen(*unet, horizon, steps);
      for (const int64_t batch : {1, 3}) {
        const auto x = torch::randn({batch, horizon, 2}), cond = torch::randn({batch, 24});
        const auto film = frozen.condition(cond);
        for (const int64_t k : {int64_t{0}, steps - 1}) {
          INFO("horizon " << horizon << ", batch " << batch << ", k " << k);
          // float32 sums in another order: 5e-5 relative to the scale of the output (measured up to 1e-5,
          // varying from run to run under load)
          const auto expected = unet->forward(x, torch::tensor(k), cond);
          const double scale = 1.0 + expected.abs().max().item<double>();
          CHECK(max_abs_diff(frozen.forward(x, k, film), expected) <= 5e-5 * scale);
        }
      }
    }
    {
      INFO("the differentiable snapshot: the same noise and the same gradients as the module");
      torch::AutoGradMode with_grad(true);  // the test case runs without
      const dnd::models::UnetInference tracked(*unet, 4, steps, /*differentiable=*/true);
      const auto x = torch::randn({3, 4, 2}), cond = torch::randn({3, 24}, torch::requires_grad());
      const auto weights = torch::randn({3, 4, 2});  // the loss sum(weights * eps) sees every output
      const auto params = unet->parameters();
      std::vector<torch::Tensor> inputs{cond};
      inputs.insert(inputs.end(), params.begin(), params.end());
      const auto expected = unet->forward(x, torch::tensor(int64_t{2}), cond);
      const auto got = tracked.forward(x, 2, tracked.condition(cond));
      CHECK(max_abs_diff(got, expected) <= 5e-5 * (1.0 + expected.abs().max().item<double>()));
      const auto expected_grads = torch::autograd::grad({(weights * expected).sum()}, inputs);
      const auto grads = torch::autograd::grad({(weights * got).sum()}, inputs);
      // One step per sample (the diffusion loss's form) equals the module at those steps.
      const auto sample_steps = torch::tensor({int64_t{0}, steps - 1, int64_t{2}});
      const auto per_sample = unet->forward(x, sample_steps, cond);
      CHECK(max_abs_diff(tracked.forward(x, 0, tracked.condition(cond, sample_steps)), per_sample) <=
            5e-5 * (1.0 + per_sample.abs().max().item<double>()));
      CHECK_THROWS_WITH(tracked.condition(cond, sample_steps.slice(0, 0, 2)),
                        Catch::Contains("steps must be int64 (3)"));
      {
        INFO("layer shapes first flattened in inference mode serve a differentiable snapshot later");
        dnd::UnetConfig small = c;
        small.global_cond_dim = 7;
        small.down_dims = {8, 24};
        dnd::models::ConditionalUnet1D other(small);
        {
          c10::InferenceMode inference;
          const dnd::models::UnetInference frozen(*other, 2, steps);
        }
        const dnd::models::UnetInference later(*other, 2, steps, /*differentiable=*/true);
        const auto y = later.forward(torch::randn({2, 2, 2}), 1, later.condition(torch::randn({2, 7})));
        const auto g = torch::autograd::grad({y.sum()}, {other->parameters().front()});
        CHECK(g[0].abs().sum().item<double>() > 0);
      }
      for (size_t i = 0; i < inputs.size(); ++i) {
        INFO("input " << i << " of " << inputs.size() << " (0: the condition, then the parameters)");
        // float32 sums in another order, relative to each gradient's scale
        const double scale = 1.0 + expected_grads[i].abs().max().item<double>();
        CHECK(max_abs_diff(grads[i], expected_grads[i]) <= 1e-4 * scale);
      }
    }
    dnd::DiffusionConfig diffusion;
    diffusion.num_steps = steps;
    diffusion.horizon = 4;
    dnd::models::DiffusionUpdate update(c, diffusion);
    const auto cond = torch::randn({2, 24});
    at::Generator g1 = dnd::make_cpu_generator(3), g2 = dnd::make_cpu_generator(3);
    const auto reference = update->sample(cond, g1);
    // 6 chained steps of the above: each step's x0 prediction divides the noise prediction's error by
    // sqrt(alpha_bar_k) (about 1/7 at the noisiest of 6 squared-cosine steps), so the per-call 5e-5 grows;
    // measured up to 6.2e-5 under load (5e-5 failed once in 25 runs beside another test binary); the
    // samples lie in [-1, 1] (clip_sample).
    CHECK(max_abs_diff(update->sample(update->inference(), cond, g2), reference) <= 3e-4);
    {
      INFO("diffusion.estimate_samples: 1 is exactly one sample; the mean of 16 has 1/4 of its spread");
      at::Generator a = dnd::make_cpu_generator(5), b = dnd::make_cpu_generator(5);
      const auto snapshot = update->inference();
      CHECK(max_abs_diff(update->estimate(snapshot, cond, a), update->sample(snapshot, cond, b)) == 0.0);
      dnd::DiffusionConfig averaged = diffusion;
      averaged.estimate_samples = 16;
      dnd::models::DiffusionUpdate mean_of_16(c, averaged);
      dnd::load_state_dict(*mean_of_16, dnd::state_dict(*update), "the one-sample update");
      // 400 independent estimates of one condition, one row each
      const auto one = cond.slice(0, 0, 1).expand({400, 24}).contiguous();
      at::Generator g = dnd::make_cpu_generator(6);
      const auto single = update->estimate(snapshot, one, g);
      const auto mean = mean_of_16->estimate(mean_of_16->inference(), one, g);
      CHECK(mean.sizes() == single.sizes());
      const double ratio = (mean.std(0) / single.std(0)).mean().item<double>();
      CHECK(ratio > 0.2);
      CHECK(ratio < 0.3);
      CHECK(max_abs_diff(mean.mean(0), single.mean(0)) < 0.25 * single.std(0).mean().item<double>());
    }
    {
      INFO("diffusion.loss_noise_draws: the loss of each sample repeated N times, one draw per copy");
      dnd::DiffusionConfig drawn = diffusion;
      drawn.loss_noise_draws = 3;
      dnd::models::DiffusionUpdate three(c, drawn);
      dnd::load_state_dict(*three, dnd::state_dict(*update), "the one-draw update");
      const auto x0 = torch::rand({2, 4, 2}) * 2 - 1;
      at::Generator a = dnd::make_cpu_generator(8), b = dnd::make_cpu_generator(8);
      const auto repeated = update->loss(x0.repeat_interleave(3, 0), cond.repeat_interleave(3, 0), a);
      CHECK(std::abs(three->loss(x0, cond, b).item<double>() - repeated.item<double>()) < 1e-7);
      CHECK_THROWS_WITH(three->loss(x0, cond.slice(0, 0, 1), b), Catch::Contains("cond must be (2, C)"));
    }
    dnd::DiffusionConfig other = diffusion;
    other.num_steps = steps + 1;
    CHECK_THROWS_WITH(dnd::models::DiffusionUpdate(c, other)->sample(update->inference(), cond, g2),
                      Catch::Contains("snapshot is for horizon 4 and K = 6"));
    const dnd::models::UnetInference frozen(*unet, 4, steps);
    CHECK_THROWS_WITH(frozen.forward(torch::randn({1, 4, 2}), steps, frozen.condition(torch::randn({1, 24}))),
                      Catch::Contains("step 6 outside [0, 6)"));
    CHECK_THROWS_WITH(dnd::models::UnetInference(*unet, 3, steps), Catch::Contains("horizon 3"));
  }
  SECTION("UnetInference on a CoreTeam predicts the same noise to the bit as on one thread") {
    // The disk cpu preset's U-Net and a two-level scale-FiLM one; teams of 2 and 3 ranks (3 ranks share 8
    // groups unevenly, 2 / 3 / 3, and the last layer's 2 channels with one idle).
    const auto [disk, scaled] = disk_and_scaled_unets();
    for (const auto& c : {disk, scaled}) {
      dnd::models::ConditionalUnet1D unet(c);
      for (auto& p : unet->parameters()) p.add_(0.1 * torch::randn_like(p));
      const int64_t steps = 5, horizon = 4;
      dnd::models::UnetInference frozen(*unet, horizon, steps);
      const dnd::models::UnetInference one_rank = frozen;  // a new snapshot's plan: a team of one rank
      frozen.use_team(nullptr);                            // layer by layer
      const auto x = torch::randn({1, horizon, c.input_dim}), cond = torch::randn({1, c.global_cond_dim});
      const auto film = frozen.condition(cond);
      std::vector<torch::Tensor> alone;
      for (int64_t k = 0; k < steps; ++k) alone.push_back(frozen.forward(x, k, film));
      for (int64_t k = 0; k < steps; ++k) {
        CHECK(torch::equal(one_rank.forward(x, k, film), alone[static_cast<size_t>(k)]));
      }
      // Two threads on one snapshot at once: whichever finds the plan in use goes layer by layer, the same bits.
      std::vector<std::thread> threads;
      std::atomic<int> mismatches{0};
      for (int t = 0; t < 2; ++t) {
        threads.emplace_back([&] {
          const torch::NoGradGuard no_grad;
          for (int i = 0; i < 200; ++i) {
            const int64_t k = i % steps;
            if (!torch::equal(one_rank.forward(x, k, film), alone[static_cast<size_t>(k)])) ++mismatches;
          }
        });
      }
      for (auto& t : threads) t.join();
      CHECK(mismatches == 0);
      for (const int ranks : {2, 3}) {
        frozen.use_team(std::make_shared<dnd::CoreTeam>(ranks));
        for (int64_t k = 0; k < steps; ++k) {
          INFO("levels " << c.down_dims.size() << ", " << ranks << " ranks, k " << k);
          CHECK(torch::equal(frozen.forward(x, k, film), alone[static_cast<size_t>(k)]));
        }
        // Other batches run as before.
        const auto x3 = torch::randn({3, horizon, c.input_dim}), cond3 = torch::randn({3, c.global_cond_dim});
        const auto with_team = frozen.forward(x3, 1, frozen.condition(cond3));
        frozen.use_team(nullptr);
        CHECK(torch::equal(with_team, frozen.forward(x3, 1, frozen.condition(cond3))));
      }
    }
    dnd::models::ConditionalUnet1D unet(scaled);
    dnd::models::UnetInference long_horizon(*unet, 64, 3);  // level 0's layers run as convolutions: no plan
    const auto x64 = torch::randn({1, 64, scaled.input_dim});
    CHECK(long_horizon.forward(x64, 0, long_horizon.condition(torch::randn({1, scaled.global_cond_dim}))).sizes() ==
          x64.sizes());
    CHECK_THROWS_WITH(long_horizon.use_team(std::make_shared<dnd::CoreTeam>(2)),
                      Catch::Contains("runs as itself") && Catch::Contains("every layer flattened"));
    torch::AutoGradMode with_grad(true);
    dnd::models::UnetInference tracked(*unet, 4, 3, /*differentiable=*/true);
    CHECK_THROWS_WITH(tracked.use_team(std::make_shared<dnd::CoreTeam>(2)), Catch::Contains("differentiable"));
  }
  SECTION("UnetInference with float16 columns: the module with its weights rounded to float16") {
    const auto [disk, scaled] = disk_and_scaled_unets();
    for (const auto& c : {disk, scaled}) {
      dnd::models::ConditionalUnet1D unet(c), rounded(c);
      for (auto& p : unet->parameters()) p.add_(0.1 * torch::randn_like(p));
      dnd::load_state_dict(*rounded, dnd::state_dict(*unet), "the U-Net");
      // Every weight of a convolution (what the flattened matrices hold) rounded to float16 and back.
      for (auto& p : rounded->parameters()) {
        if (p.dim() == 3) p.copy_(p.to(torch::kHalf).to(torch::kFloat32));
      }
      const int64_t steps = 4, horizon = 4;
      dnd::models::UnetInference halved(*unet, horizon, steps), reference(*rounded, horizon, steps),
          exact(*unet, horizon, steps);
      halved.use_float16_columns();
      for (const int64_t batch : {1, 3}) {  // batch 1: the float16 pass; 3: the widened matrices
        const auto x = torch::randn({batch, horizon, c.input_dim}), cond = torch::randn({batch, c.global_cond_dim});
        for (int64_t k = 0; k < steps; ++k) {
          INFO("levels " << c.down_dims.size() << ", batch " << batch << ", k " << k);
          const auto expected = reference.forward(x, k, reference.condition(cond));
          const auto got = halved.forward(x, k, halved.condition(cond));
          const double scale = 1.0 + expected.abs().max().item<double>();
          // The same weights, float32 sums in another order (as the float32 snapshot against the module).
          CHECK(max_abs_diff(got, expected) <= 5e-5 * scale);
          // Against the float32 weights: each weight moved by at most 2^-11 of itself.
          const double moved = max_abs_diff(got, exact.forward(x, k, exact.condition(cond)));
          CHECK(moved > 0);
          CHECK(moved <= 1e-2 * scale);
        }
      }
      // On a team: the same bits as alone, and the float16 columns survive use_team.
      const auto x = torch::randn({1, horizon, c.input_dim}), cond = torch::randn({1, c.global_cond_dim});
      const auto film = halved.condition(cond);
      const auto alone = halved.forward(x, 2, film);
      halved.use_team(std::make_shared<dnd::CoreTeam>(2));
      CHECK(torch::equal(halved.forward(x, 2, film), alone));
    }
    torch::AutoGradMode with_grad(true);
    dnd::models::ConditionalUnet1D unet(disk);
    dnd::models::UnetInference tracked(*unet, 4, 3, /*differentiable=*/true);
    CHECK_THROWS_WITH(tracked.use_float16_columns(), Catch::Contains("differentiable"));
  }
  SECTION("wrong shapes are errors that say what was expected") {
    const dnd::UnetConfig reference;  // input 2, condition 256, levels [64, 128, 256]
    dnd::models::ConditionalUnet1D unet(reference);
    CHECK_THROWS_WITH(unet->forward(torch::randn({1, 4, 3}), torch::tensor(0), torch::randn({1, 256})),
                      Catch::Contains("sample must be (B, H, 2)"));
    CHECK_THROWS_WITH(unet->forward(torch::randn({1, 6, 2}), torch::tensor(0), torch::randn({1, 256})),
                      Catch::Contains("not divisible by 4"));
    CHECK_THROWS_WITH(unet->forward(torch::randn({1, 4, 2}), torch::tensor(0), torch::randn({1, 255})),
                      Catch::Contains("cond must be (1, 256)"));
  }
}
