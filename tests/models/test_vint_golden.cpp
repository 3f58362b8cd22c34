#include "tests/test_support.h"

#include <torch/torch.h>

#include "models/conditional_unet1d.h"
#include "models/fast/cpu_kernels.h"
#include "models/efficientnet_b0.h"
#include "models/vint.h"
#include "src/core/checkpoint.h"

using dnd::testing::max_abs_diff;

namespace {

// Recommended pass criteria of the golden README: outputs 2e-5 (about 10x the float32 spread), inter/ 1e-4.
constexpr double kOutputTolerance = 2e-5;
constexpr double kInterTolerance = 1e-4;

int64_t state_dict_numel(const torch::nn::Module& module) {
  int64_t n = 0;
  for (const auto& [name, t] : dnd::state_dict(module)) n += t.numel();
  return n;
}

// `weights` with the entries of `overrides` replaced (each must exist in `weights`).
dnd::TensorMap overridden(dnd::TensorMap weights, const dnd::TensorMap& overrides) {
  for (const auto& [name, t] : overrides) weights.at(name) = t;
  return weights;
}

// (B, 3N, H, W) -> the N images of each sample stacked slot-major: row s*B + b.
torch::Tensor slot_major_images(const torch::Tensor& obs) {
  const int64_t b = obs.size(0), n = obs.size(1) / 3;
  return torch::cat(obs.split(3, 1), 0).view({n * b, 3, obs.size(2), obs.size(3)});
}

}  // namespace

TEST_CASE("EfficientNetB0 with GroupNorm equals the official implementation (golden effnet_b0_gn.pt)",
          "[vint][efficientnet][golden]") {
  const std::string path = dnd::testing::golden_file_or_skip("effnet_b0_gn.pt");
  if (path.empty()) return;
  const dnd::TensorMap golden = dnd::load_tensor_file(path, dnd::Checksum::kOptional);
  REQUIRE(dnd::testing::golden_has(golden, {"meta/total_params", "input/x"}, "efficientnet golden"));
  dnd::models::EfficientNetB0 net;
  net->eval();
  torch::NoGradGuard no_grad;

  const auto weights = dnd::select_prefix(golden, "param/");
  CHECK(dnd::models::count_parameters(*net) == golden.at("meta/total_params").item<int64_t>());
  REQUIRE(weights.size() == dnd::state_dict(*net).size());
  dnd::load_state_dict(*net, weights, path);
  const auto& x = golden.at("input/x");

  SECTION("pooled features and intermediate maps") {
    if (!dnd::testing::golden_has(golden, {"inter/extract_features", "output/out"}, "efficientnet output")) return;
    const auto features = net->forward(x);
    CHECK(max_abs_diff(features, golden.at("inter/extract_features")) <= kInterTolerance);
    const double diff = max_abs_diff(net->forward_pooled(x), golden.at("output/out"));
    std::cout << "[vint] effnet_b0_gn output/out max abs diff " << diff << std::endl;
    CHECK(diff <= kOutputTolerance);
  }
  SECTION("perturbed norm weights and biases") {
    if (!dnd::testing::golden_has_prefix(golden, "param_pert/", "efficientnet perturbed") ||
        !dnd::testing::golden_has(golden, {"output/out_pert"}, "efficientnet perturbed"))
      return;
    const auto pert = dnd::select_prefix(golden, "param_pert/");
    dnd::load_state_dict(*net, overridden(weights, pert), path + " [param_pert]");
    const double diff = max_abs_diff(net->forward_pooled(x), golden.at("output/out_pert"));
    std::cout << "[vint] effnet_b0_gn output/out_pert max abs diff " << diff << std::endl;
    CHECK(diff <= kOutputTolerance);
  }
}

TEST_CASE("Vint equals the official DnDFilter ViNT (golden vint_dnd.pt)", "[vint][golden]") {
  const std::string path = dnd::testing::golden_file_or_skip("vint_dnd.pt");
  if (path.empty()) return;
  const dnd::TensorMap golden = dnd::load_tensor_file(path, dnd::Checksum::kOptional);
  REQUIRE(dnd::testing::golden_has(golden, {"meta/context_size", "meta/total_params", "input/obs_img"},
                                   "vint golden"));
  const auto weights = dnd::select_prefix(golden, "param/");
  // The config the file was made with: the context from meta/, the widths and the layer count from the
  // weights' shapes. The head count is not recorded (no weight's shape depends on it): the reference's 4.
  dnd::VintConfig config;
  config.context_size = golden.at("meta/context_size").item<int64_t>();
  config.encoding_size = weights.at("compress_obs_enc.weight").size(0);
  config.ff_dim_factor = weights.at("sa_encoder.layers.0.linear1.weight").size(0) / config.encoding_size;
  config.attention_layers = 0;
  while (weights.count("sa_encoder.layers." + std::to_string(config.attention_layers) + ".linear1.weight")) {
    ++config.attention_layers;
  }
  dnd::models::Vint vint(config);
  vint->eval();
  torch::NoGradGuard no_grad;

  CHECK(dnd::models::count_parameters(*vint) == golden.at("meta/total_params").item<int64_t>());
  int64_t weight_numel = 0;
  for (const auto& [name, t] : weights) weight_numel += t.numel();
  CHECK(state_dict_numel(*vint) == weight_numel);  // parameters and the position-encoding buffer
  REQUIRE(weights.size() == dnd::state_dict(*vint).size());
  // The freshly built position encoding is the official buffer (up to float32 sin/cos rounding).
  CHECK(max_abs_diff(vint->positional_encoding->pos_enc, weights.at("positional_encoding.pos_enc")) <= 1e-6);
  dnd::load_state_dict(*vint, weights, path);
  const auto& obs = golden.at("input/obs_img");

  SECTION("output and per-image tokens") {
    if (!dnd::testing::golden_has(golden, {"output/out", "inter/compress_obs_enc"}, "vint output")) return;
    const double diff = max_abs_diff(vint->forward(obs), golden.at("output/out"));
    std::cout << "[vint] vint_dnd output/out max abs diff " << diff << std::endl;
    CHECK(diff <= kOutputTolerance);
    CHECK(max_abs_diff(vint->encode_images(slot_major_images(obs)), golden.at("inter/compress_obs_enc")) <=
          kInterTolerance);
  }
  SECTION("perturbed norm weights and attention biases") {
    if (!dnd::testing::golden_has_prefix(golden, "param_pert/", "vint perturbed") ||
        !dnd::testing::golden_has(golden, {"output/out_pert"}, "vint perturbed"))
      return;
    const auto pert = dnd::select_prefix(golden, "param_pert/");
    dnd::load_state_dict(*vint, overridden(weights, pert), path + " [param_pert]");
    const double diff = max_abs_diff(vint->forward(obs), golden.at("output/out_pert"));
    std::cout << "[vint] vint_dnd output/out_pert max abs diff " << diff << std::endl;
    CHECK(diff <= kOutputTolerance);
  }
  SECTION("a shorter context: the same weights with the position encoding of meta/pos_enc_ctx3") {
    if (!dnd::testing::golden_has(golden, {"meta/pos_enc_ctx3", "input/obs_img_ctx3", "output/out_ctx3"},
                                  "vint shorter context"))
      return;
    dnd::VintConfig ctx3 = config;
    ctx3.context_size = golden.at("meta/pos_enc_ctx3").size(1) - 2;  // the encoding has context_size + 2 rows
    dnd::models::Vint vint3(ctx3);
    vint3->eval();
    dnd::load_state_dict(
        *vint3, overridden(weights, {{"positional_encoding.pos_enc", golden.at("meta/pos_enc_ctx3")}}),
        path + " [ctx3]");
    const double diff =
        max_abs_diff(vint3->forward(golden.at("input/obs_img_ctx3")), golden.at("output/out_ctx3"));
    std::cout << "[vint] vint_dnd output/out_ctx3 max abs diff " << diff << std::endl;
    CHECK(diff <= kOutputTolerance);
  }
  SECTION("tokens cached per image and aggregated later give the forward's output") {
    if (!dnd::testing::golden_has_prefix(golden, "param_pert/", "vint cached tokens") ||
        !dnd::testing::golden_has(golden, {"output/out_pert"}, "vint cached tokens"))
      return;
    const auto pert = dnd::select_prefix(golden, "param_pert/");
    dnd::load_state_dict(*vint, overridden(weights, pert), path + " [param_pert]");
    const int64_t batch = obs.size(0), n = vint->num_tokens();
    std::vector<torch::Tensor> slots;  // each slot's images encoded on their own, as a filter caches them
    for (const auto& image : obs.split(3, 1)) slots.push_back(vint->encode_images(image));
    const auto tokens = torch::stack(slots, 1);  // (B, N, E)
    REQUIRE(tokens.sizes() == torch::IntArrayRef({batch, n, config.encoding_size}));
    CHECK(max_abs_diff(vint->aggregate(tokens), golden.at("output/out_pert")) <= kOutputTolerance);
    CHECK(max_abs_diff(vint->aggregate(tokens), vint->forward(obs)) <= 1e-5);
    // A filter's step: one sample, no gradient, the transformer's projections by the few-rows kernel.
    torch::NoGradGuard no_grad;
    REQUIRE(n <= dnd::models::kFewRows);
    CHECK(max_abs_diff(vint->aggregate(tokens.narrow(0, 0, 1)), golden.at("output/out_pert").narrow(0, 0, 1)) <=
          kOutputTolerance);
  }
}

TEST_CASE("Vint with the small-cnn encoder: shapes, split forward, training mode, errors", "[vint]") {
  dnd::VintConfig config;
  config.encoder = "small-cnn";
  config.small_cnn_channels = {16, 32, 64};
  config.context_size = 2;
  config.encoding_size = 32;
  config.attention_heads = 2;
  config.attention_layers = 2;
  dnd::models::Vint vint(config);
  const auto obs = torch::randn({4, 9, 32, 32});

  SECTION("shapes and names") {
    CHECK(vint->encoder_width() == 3 * 64);  // mean + soft-argmax x, y per channel
    const auto names = dnd::state_dict(*vint);
    CHECK(names.count("obs_encoder.stages.2.0.weight") == 1);
    CHECK(names.count("sa_encoder.layers.1.self_attn.in_proj_weight") == 1);
    CHECK(names.at("positional_encoding.pos_enc").sizes() == torch::IntArrayRef({1, 4, 32}));
    // Like the official deep copy of the template layer, all layers start from the same values.
    CHECK(torch::equal(names.at("sa_layer.linear1.weight"), names.at("sa_encoder.layers.1.linear1.weight")));
  }
  SECTION("encode_images + aggregate equals forward in eval mode") {
    vint->eval();
    torch::NoGradGuard no_grad;
    const auto out = vint->forward(obs);
    CHECK(out.sizes() == torch::IntArrayRef({4, 32}));
    const auto tokens = vint->encode_images(slot_major_images(obs)).view({3, 4, 32}).transpose(0, 1);
    CHECK(max_abs_diff(vint->aggregate(tokens), out) <= 1e-6);
    // The CPU kernels of inference (here the transformer's 12-row projections) against the modules.
    vint->use_inference_kernels(false);
    CHECK(max_abs_diff(vint->forward(obs), out) <= 1e-5);
    vint->use_inference_kernels(true);
    // One image at a time (batch 1) gives the same tokens as the batch.
    CHECK(max_abs_diff(vint->encode_images(obs.narrow(0, 1, 1).narrow(1, 3, 3)),
                       tokens.select(1, 1).narrow(0, 1, 1)) <= 1e-6);
  }
  SECTION("training mode: dropout is active and gradients reach the encoder") {
    vint->train();
    const auto a = vint->forward(obs);
    const auto b = vint->forward(obs);
    CHECK(max_abs_diff(a, b) > 0);
    a.square().mean().backward();
    const auto grad = vint->small_cnn->stages[0]->as<torch::nn::Sequential>()->ptr(0)->parameters()[0].grad();
    REQUIRE(grad.defined());
    CHECK(grad.abs().sum().item<double>() > 0);
  }
  SECTION("wrong shapes are errors that say what was expected") {
    torch::NoGradGuard no_grad;
    CHECK_THROWS_WITH(vint->forward(torch::randn({1, 12, 32, 32})),
                      Catch::Contains("obs must be (B, 9, H, W)"));
    CHECK_THROWS_WITH(vint->aggregate(torch::randn({1, 4, 32})),
                      Catch::Contains("tokens must be (B, 3, 32)"));
    CHECK_THROWS_WITH(vint->encode_images(torch::randn({1, 4, 32, 32})),
                      Catch::Contains("images must be (M, 3, H, W)"));
  }
}

TEST_CASE("EfficientNetB0 in training mode: drop-connect per sample from the default generator",
          "[vint][efficientnet]") {
  dnd::models::EfficientNetB0 net;
  net->train();
  torch::NoGradGuard no_grad;
  const auto x = torch::randn({2, 3, 64, 64});
  torch::manual_seed(7);
  const auto a = net->forward_pooled(x);
  torch::manual_seed(7);
  const auto b = net->forward_pooled(x);
  torch::manual_seed(8);
  const auto c = net->forward_pooled(x);
  CHECK(torch::equal(a, b));
  CHECK(max_abs_diff(a, c) > 0);
  net->eval();
  CHECK(net->forward(x).sizes() == torch::IntArrayRef({2, 1280, 2, 2}));
}
