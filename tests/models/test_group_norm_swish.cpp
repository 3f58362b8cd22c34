#include "tests/test_support.h"

#include <torch/torch.h>

#include "models/efficientnet_b0.h"
#include "models/group_norm_swish.h"

using dnd::testing::max_abs_diff;

namespace {

// A channels-last map (B, C, H, W) of scale `scale` around `offset` (a large offset tests the statistics).
torch::Tensor map(int64_t b, int64_t c, int64_t h, int64_t w, double scale, double offset) {
  return (torch::randn({b, c, h, w}) * scale + offset).contiguous(at::MemoryFormat::ChannelsLast);
}

}  // namespace

TEST_CASE("group_norm_swish equals GroupNorm + SiLU, its channel means the mean over space",
          "[efficientnet][kernels]") {
  torch::manual_seed(3);
  SECTION("EfficientNet's shapes, odd sizes, batches, with and without Swish") {
    struct Case {
      int64_t b, c, h, w;
      double scale, offset;
    };
    for (const auto& k : {Case{1, 96, 64, 64, 1, 0}, Case{2, 32, 7, 5, 3, 10}, Case{3, 1152, 4, 4, 0.5, -2},
                          Case{1, 16, 1, 1, 1, 0}, Case{2, 48, 9, 3, 20, 100}}) {
      auto norm = dnd::models::efficientnet_group_norm(k.c);
      {
        torch::NoGradGuard no_grad;
        norm->weight.uniform_(0.5, 2);
        norm->bias.uniform_(-1, 1);
      }
      const auto x = map(k.b, k.c, k.h, k.w, k.scale, k.offset);
      torch::NoGradGuard no_grad;
      REQUIRE(dnd::models::fused_group_norm_applies(x, norm));
      // The reference in double: LibTorch's float GroupNorm itself is off by ~1e-5 at offset 100.
      const auto expected = torch::group_norm(x.to(torch::kFloat64), norm->options.num_groups(),
                                              norm->weight.to(torch::kFloat64), norm->bias.to(torch::kFloat64),
                                              norm->options.eps());
      const auto expected_swish = torch::silu(expected);
      torch::Tensor means;
      const auto fused = dnd::models::group_norm_swish(x, norm, true, &means);
      INFO("shape " << x.sizes() << " scale " << k.scale << " offset " << k.offset);
      // The normalised values are O(1) with weights up to 2 and biases up to 1: float rounding of the input,
      // the scale and the exponential stays within a few ulp of values below ~8.
      CHECK(max_abs_diff(fused, expected_swish) <= 1e-5);
      CHECK(fused.is_contiguous(at::MemoryFormat::ChannelsLast));
      CHECK(max_abs_diff(means, expected_swish.mean({2, 3}, true)) <= 1e-5);
      CHECK(max_abs_diff(dnd::models::group_norm_swish(x, norm, false), expected) <= 1e-5);
    }
  }
  SECTION("Swish saturates as SiLU does far out (no overflow of the exponential)") {
    auto norm = dnd::models::efficientnet_group_norm(16);
    torch::NoGradGuard no_grad;
    norm->weight.fill_(200);  // normalised values of +-1 become +-200
    norm->bias.zero_();
    const auto x = map(1, 16, 8, 8, 1, 0);
    const auto fused = dnd::models::group_norm_swish(x, norm, true);
    CHECK(torch::isfinite(fused).all().item<bool>());
    CHECK(max_abs_diff(fused, torch::silu(norm->forward(x))) <= 1e-3);  // values up to ~600: 2 ulp
  }
  SECTION("where it does not apply, and the error that says why") {
    auto norm = dnd::models::efficientnet_group_norm(32);
    const auto x = map(1, 32, 8, 8, 1, 0);
    CHECK_FALSE(dnd::models::fused_group_norm_applies(x, norm));  // grad mode on
    torch::NoGradGuard no_grad;
    CHECK_FALSE(dnd::models::fused_group_norm_applies(x.contiguous(), norm));
    CHECK_FALSE(dnd::models::fused_group_norm_applies(x.to(torch::kFloat64), norm));
    CHECK_THROWS_WITH(dnd::models::group_norm_swish(x.contiguous(), norm, true),
                      Catch::Contains("channels-last") && Catch::Contains("[1, 32, 8, 8]"));
    CHECK_THROWS_WITH(dnd::models::group_norm_swish(map(1, 48, 8, 8, 1, 0), norm, true),
                      Catch::Contains("48 channels"));
  }
  SECTION("EfficientNet-B0 in inference equals its modules' path (the same network with grad mode on)") {
    dnd::models::EfficientNetB0 net;
    net->eval();
    const auto x = torch::randn({2, 3, 96, 128});
    const auto modules = net->forward(x).detach();
    torch::NoGradGuard no_grad;
    const auto fused = net->forward(x);
    CHECK(max_abs_diff(fused, modules) <= 1e-4 * (1 + modules.abs().max().item<double>()));
  }
}
