#include "tests/test_support.h"

#include <torch/torch.h>

#include "models/conditional_unet1d.h"
#include "models/diffusion_update.h"
#include "src/core/checkpoint.h"

using dnd::testing::max_abs_diff;

namespace {

dnd::UnetConfig golden_unet_config() {
  dnd::UnetConfig c;  // reference: input 2, cond 256, step embedding 256, [64, 128, 256], kernel 3, 8 groups
  return c;
}

}  // namespace

TEST_CASE("ConditionalUnet1D equals the official implementation (golden unet_3l.pt)", "[unet][golden]") {
  const std::string path = dnd::testing::golden_file_or_skip("unet_3l.pt");
  if (path.empty()) return;
  const dnd::TensorMap golden = dnd::load_tensor_file(path);
  dnd::models::ConditionalUnet1D unet(golden_unet_config());
  unet->eval();
  torch::NoGradGuard no_grad;

  const auto weights = dnd::select_prefix(golden, "param/");
  CHECK(dnd::models::count_parameters(*unet) == 3849538);
  CHECK(dnd::models::count_parameters(*unet) == golden.at("meta/total_params").item<int64_t>());
  REQUIRE(weights.size() == 148);
  dnd::load_state_dict(*unet, weights, path);

  const auto& sample = golden.at("input/sample");
  const auto& cond = golden.at("input/global_cond");

  SECTION("tensor timestep") {
    CHECK(max_abs_diff(unet->forward(sample, golden.at("input/timestep"), cond), golden.at("output/out")) <=
          1e-5);
  }
  SECTION("scalar timestep broadcast to the batch") {
    const auto out = unet->forward(sample, golden.at("input/timestep_scalar"), cond);
    CHECK(max_abs_diff(out, golden.at("output/out_t_scalar")) <= 1e-5);
  }
  SECTION("perturbed norm and bias weights") {
    auto perturbed = weights;
    const auto pert = dnd::select_prefix(golden, "param_pert/");
    REQUIRE(pert.size() == 50);
    for (const auto& [name, t] : pert) perturbed.at(name) = t;
    dnd::load_state_dict(*unet, perturbed, path + " [param_pert]");
    CHECK(max_abs_diff(unet->forward(sample, golden.at("input/timestep"), cond),
                       golden.at("output/out_pert")) <= 1e-5);
  }
  SECTION("the same weights load into DiffusionUpdate under the official 'noise_pred_net.' prefix") {
    dnd::DiffusionConfig diffusion;
    dnd::models::DiffusionUpdate update(golden_unet_config(), diffusion);
    dnd::TensorMap prefixed;
    for (const auto& [name, t] : weights) prefixed["noise_pred_net." + name] = t;
    dnd::load_state_dict(*update, prefixed, path);
    update->eval();
    CHECK(max_abs_diff(update->unet->forward(sample, golden.at("input/timestep"), cond),
                       golden.at("output/out")) <= 1e-5);
  }
}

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
  SECTION("wrong shapes are errors that say what was expected") {
    dnd::models::ConditionalUnet1D unet(golden_unet_config());
    CHECK_THROWS_WITH(unet->forward(torch::randn({1, 4, 3}), torch::tensor(0), torch::randn({1, 256})),
                      Catch::Contains("sample must be (B, H, 2)"));
    CHECK_THROWS_WITH(unet->forward(torch::randn({1, 6, 2}), torch::tensor(0), torch::randn({1, 256})),
                      Catch::Contains("not divisible by 4"));
    CHECK_THROWS_WITH(unet->forward(torch::randn({1, 4, 2}), torch::tensor(0), torch::randn({1, 255})),
                      Catch::Contains("cond must be (1, 256)"));
  }
}
