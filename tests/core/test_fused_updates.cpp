// The fused AdamW and EMA passes against LibTorch's ops, to the bit, at the cpu preset's U-Net shapes.
#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>

#include "models/conditional_unet1d.h"
#include "src/core/config.h"
#include "src/core/fused_updates.h"

namespace {

// Two U-Nets with the same weights, each under AdamW with two groups (as optim.lr_scales makes them: the
// second at 100 times the rate).
struct Replica {
  dnd::models::ConditionalUnet1D unet;
  torch::optim::AdamW optimizer;
  Replica(const dnd::UnetConfig& options, const dnd::models::ConditionalUnet1D& from)
      : unet(options), optimizer(groups(unet)) {
    torch::NoGradGuard no_grad;
    const auto source = from->parameters();
    const auto target = unet->parameters();
    for (size_t i = 0; i < source.size(); ++i) target[i].copy_(source[i]);
  }
  static std::vector<torch::optim::OptimizerParamGroup> groups(dnd::models::ConditionalUnet1D& unet) {
    const auto options = torch::optim::AdamWOptions(3e-4).betas({0.9, 0.999}).eps(1e-8).weight_decay(0.01);
    std::vector<torch::Tensor> first, second;
    for (const auto& p : unet->named_parameters())
      (p.key().rfind("final_conv", 0) == 0 ? second : first).push_back(p.value());
    std::vector<torch::optim::OptimizerParamGroup> out;
    out.emplace_back(first, std::make_unique<torch::optim::AdamWOptions>(options));
    auto scaled = std::make_unique<torch::optim::AdamWOptions>(options);
    scaled->lr(3e-2);
    out.emplace_back(second, std::move(scaled));
    return out;
  }
};

}  // namespace

TEST_CASE("fused AdamW and EMA updates equal LibTorch's to the bit", "[ema][optim]") {
  // The probe found the rounding of this LibTorch: otherwise every step would run LibTorch's ops.
  REQUIRE(dnd::fused_adamw_in_use());
  REQUIRE(dnd::fused_ema_in_use());
  const auto config = dnd::load_config(dnd::testing::source_path("configs/disk/cpu.yaml"));
  torch::manual_seed(7);
  dnd::models::ConditionalUnet1D start(config.model.unet);
  Replica reference(config.model.unet, start), fused(config.model.unet, start);
  const auto ref_params = reference.unet->parameters();
  const auto fused_params = fused.unet->parameters();
  REQUIRE(ref_params.size() > 50);

  SECTION("five AdamW steps: weights and both moments") {
    auto generator = at::detail::createCPUGenerator(11);
    for (int step = 0; step < 5; ++step) {
      for (size_t i = 0; i < ref_params.size(); ++i) {
        // Gradients of several magnitudes; one parameter without a gradient in step 2 (AdamW skips it).
        const auto g = torch::randn(ref_params[i].sizes(), generator) * std::pow(10.0, static_cast<double>(i % 7) - 4);
        const bool skipped = step == 2 && i == 3;
        ref_params[i].mutable_grad() = skipped ? torch::Tensor() : g.clone();
        fused_params[i].mutable_grad() = skipped ? torch::Tensor() : g.clone();
      }
      const auto version = fused_params[0]._version();
      reference.optimizer.step();
      dnd::adamw_step(fused.optimizer);
      CHECK(fused_params[0]._version() > version);  // as an in-place op: autograd sees the change
    }
    for (size_t i = 0; i < ref_params.size(); ++i) {
      INFO("parameter " << i << " of shape " << ref_params[i].sizes());
      CHECK(torch::equal(ref_params[i], fused_params[i]));
      const auto key = [](const torch::Tensor& p) { return dnd::adamw_state_key(p); };
      const auto& a = static_cast<torch::optim::AdamWParamState&>(*reference.optimizer.state().at(key(ref_params[i])));
      const auto& b = static_cast<torch::optim::AdamWParamState&>(*fused.optimizer.state().at(key(fused_params[i])));
      CHECK(a.step() == b.step());
      CHECK(torch::equal(a.exp_avg(), b.exp_avg()));
      CHECK(torch::equal(a.exp_avg_sq(), b.exp_avg_sq()));
    }
    // The step moved the weights (the comparison above is not of two untouched copies).
    CHECK_FALSE(torch::equal(ref_params[0], start->parameters()[0]));
  }

  SECTION("the EMA fold at the schedule's decays") {
    torch::NoGradGuard no_grad;
    for (size_t i = 0; i < ref_params.size(); ++i) {
      auto a = ref_params[i].clone(), b = ref_params[i].clone();
      const auto value = torch::randn_like(a);
      for (const double decay : {0.0, 0.405396, 0.822172, 0.9999}) {
        a.mul_(decay).add_(value, 1.0 - decay);
        dnd::ema_fold(b, value, decay);
      }
      INFO("parameter " << i);
      CHECK(torch::equal(a, b));
    }
    // A non-contiguous average takes LibTorch's ops, with the same result.
    auto a = torch::randn({6, 4}), value = torch::randn({4, 6});
    auto b = a.clone();
    auto at = a.t(), bt = b.t();
    at.mul_(0.9).add_(value, 0.1);
    dnd::ema_fold(bt, value, 0.9);
    CHECK(torch::equal(a, b));
  }
}
