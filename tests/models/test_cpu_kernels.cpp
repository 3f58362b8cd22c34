#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>
#include <tuple>
#include <utility>
#include <vector>

#include "models/efficientnet_b0.h"
#include "models/fast/cpu_kernels.h"
#include "models/fast/recomputed_activations.h"
#include "models/vint.h"
#include "src/core/core_team.h"

using dnd::testing::max_abs_diff;

namespace {

// A channels-last map (B, C, H, W) of scale `scale` around `offset` (a large offset tests the statistics).
torch::Tensor map(int64_t b, int64_t c, int64_t h, int64_t w, double scale, double offset) {
  return (torch::randn({b, c, h, w}) * scale + offset).contiguous(at::MemoryFormat::ChannelsLast);
}

}  // namespace

TEST_CASE("CPU kernels: group_norm_swish, group_norm_mish_, affine_columns, linear_for_inference equal LibTorch's ops",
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
  SECTION("group_norm_mish_ equals GroupNorm + Mish, then FiLM's bias or scale and bias") {
    struct Case {
      int64_t b, c, l, groups;
      double scale, offset;
    };
    for (const auto& k : {Case{1, 256, 1, 8, 1, 0}, Case{2, 64, 4, 8, 5, 3}, Case{3, 128, 2, 8, 0.3, -1},
                          Case{1, 16, 7, 4, 30, 200}}) {
      const auto x = torch::randn({k.b, k.c, k.l}) * k.scale + k.offset;
      const auto weight = torch::rand({k.c}) * 1.5 + 0.5, bias = torch::rand({k.c}) * 2 - 1;
      const auto film = torch::randn({k.b, 2 * k.c});  // per sample: C scales, then C biases
      const auto reference = torch::mish(torch::group_norm(x.to(torch::kFloat64), k.groups,
                                                           weight.to(torch::kFloat64), bias.to(torch::kFloat64)));
      const auto film64 = film.to(torch::kFloat64).unsqueeze(-1);
      INFO("shape " << x.sizes() << " groups " << k.groups << " scale " << k.scale << " offset " << k.offset);
      const dnd::models::GroupNormParameters norm{k.groups, 1e-5, weight, bias};
      auto plain = x.clone();
      dnd::models::group_norm_mish_(plain, norm);
      CHECK(max_abs_diff(plain, reference) <= 1e-5);
      auto with_bias = x.clone();  // the first C offsets as biases
      dnd::models::group_norm_mish_(with_bias, norm, {film.data_ptr<float>(), 2 * k.c, false});
      CHECK(max_abs_diff(with_bias, reference + film64.narrow(1, 0, k.c)) <= 1e-5);
      auto with_scale = x.clone();
      dnd::models::group_norm_mish_(with_scale, norm, {film.data_ptr<float>(), 2 * k.c, true});
      CHECK(max_abs_diff(with_scale, reference * film64.narrow(1, 0, k.c) + film64.narrow(1, k.c, k.c)) <= 1e-5);
    }
    // A batch (its samples' statistics summed side by side, four at a time) gives each sample to the bit what
    // the sample alone gives, with FiLM and without, at one thread and at two.
    {
      const int64_t b = 7, c = 64, l = 4;
      const auto x = torch::randn({b, c, l}) * 2 + 0.5;
      const auto film = torch::randn({b, 2 * c});
      const dnd::models::GroupNormParameters norm{8, 1e-5, torch::rand({c}) + 0.5, torch::rand({c}) - 0.5};
      const int threads = at::get_num_threads();
      for (const int t : {1, 2}) {
        at::set_num_threads(t);
        auto batch = x.clone();
        dnd::models::group_norm_mish_(batch, norm, {film.data_ptr<float>(), 2 * c, true});
        for (int64_t i = 0; i < b; ++i) {
          auto alone = x.narrow(0, i, 1).clone();
          dnd::models::group_norm_mish_(alone, norm, {film.data_ptr<float>() + i * 2 * c, 2 * c, true});
          CHECK(torch::equal(batch.narrow(0, i, 1), alone));
        }
      }
      at::set_num_threads(threads);
    }
    auto wrong = torch::randn({1, 24, 2});
    CHECK_THROWS_WITH(dnd::models::group_norm_mish_(wrong, {5, 1e-5, torch::ones({24}), torch::zeros({24})}),
                      Catch::Contains("24 channels, 5 groups"));
    auto strided = torch::randn({1, 4, 16}).transpose(1, 2);
    CHECK_THROWS_WITH(dnd::models::group_norm_mish_(strided, {1, 1e-5, torch::ones({16}), torch::zeros({16})}),
                      Catch::Contains("contiguous"));
  }
  SECTION("affine_columns equals LibTorch's matrix-vector product, with and without the bias") {
    for (const auto& [in, out] : {std::pair<int64_t, int64_t>{37, 19}, {256, 512}, {3, 1}, {1024, 64}}) {
      const auto columns = torch::randn({in, out}), x = torch::randn({in}), bias = torch::randn({out});
      auto y = torch::empty({out});
      dnd::models::affine_columns(x.data_ptr<float>(), columns.data_ptr<float>(), bias.data_ptr<float>(),
                                  y.data_ptr<float>(), in, out);
      INFO("in " << in << " out " << out);
      // Sums of up to 1024 products of unit normals: float rounding of the order, ~1e-6 relative to sqrt(in).
      const double tolerance = 1e-5 * std::sqrt(static_cast<double>(in));
      CHECK(max_abs_diff(y, at::addmv(bias, columns.t(), x)) <= tolerance);
      dnd::models::affine_columns(x.data_ptr<float>(), columns.data_ptr<float>(), nullptr, y.data_ptr<float>(), in,
                                  out);
      CHECK(max_abs_diff(y, at::mv(columns.t(), x)) <= tolerance);
    }
  }
  SECTION("affine_columns_float16 equals affine_columns on the widened matrix, in every instruction set") {
    using dnd::models::InstructionSet;
    for (const auto set : {InstructionSet::kBaseline, InstructionSet::kAvx2, InstructionSet::kAvx512}) {
      if (!dnd::models::cpu_supports(set)) continue;
      // Odd sizes (tails of 16 and 8 outputs, inputs not a multiple of 4) and the U-Net's 256 x 512.
      for (const auto& [in, out] : {std::pair<int64_t, int64_t>{37, 19}, {256, 512}, {3, 1}, {1024, 64}, {6, 33}}) {
        const auto half = torch::randn({in, out}).to(torch::kHalf), x = torch::randn({in}), bias = torch::randn({out});
        const auto widened = half.to(torch::kFloat32);
        const auto* bits = reinterpret_cast<const uint16_t*>(half.data_ptr<at::Half>());
        auto y = torch::empty({out}), expected = torch::empty({out});
        dnd::models::affine_columns_float16(x.data_ptr<float>(), bits, bias.data_ptr<float>(), y.data_ptr<float>(),
                                            in, out, set);
        dnd::models::affine_columns(x.data_ptr<float>(), widened.data_ptr<float>(), bias.data_ptr<float>(),
                                    expected.data_ptr<float>(), in, out);
        INFO("instruction set " << static_cast<int>(set) << ", in " << in << " out " << out);
        // The same products; the sums may differ only where one pass contracts a multiply-add the other rounds.
        CHECK(max_abs_diff(y, expected) <= 1e-5 * std::sqrt(static_cast<double>(in)));
        dnd::models::affine_columns_float16(x.data_ptr<float>(), bits, nullptr, y.data_ptr<float>(), in, out, set);
        CHECK(max_abs_diff(y, at::mv(widened.t(), x)) <= 1e-5 * std::sqrt(static_cast<double>(in)));
      }
      // Widening is exact, subnormals, zeros and the largest half included: a unit x reads one row back.
      const auto special = torch::tensor({0.0f, -0.0f, 6.0e-8f, -6.0e-5f, 65504.0f, -2.5f, 1.0f / 3, 1e-3f},
                                         torch::kFloat32).to(torch::kHalf).view({1, 8}).repeat({5, 1}).contiguous();
      const auto* bits = reinterpret_cast<const uint16_t*>(special.data_ptr<at::Half>());
      for (int64_t row = 0; row < 5; ++row) {  // rows 0-3 through the four-row pass, row 4 alone
        auto x = torch::zeros({5});
        x[row] = 1.0f;
        auto y = torch::empty({8});
        dnd::models::affine_columns_float16(x.data_ptr<float>(), bits, nullptr, y.data_ptr<float>(), 5, 8, set);
        CHECK(torch::equal(y, special[row].to(torch::kFloat32)));
      }
    }
  }
  SECTION("the few-rows linear pass equals F::linear for 1..16 rows, odd sizes, with and without the bias, in "
          "every instruction set this CPU has") {
    torch::NoGradGuard no_grad;
    using dnd::models::InstructionSet;
    std::vector<InstructionSet> sets;
    for (const auto set : {InstructionSet::kBaseline, InstructionSet::kAvx2, InstructionSet::kAvx512})
      if (dnd::models::cpu_supports(set)) sets.push_back(set);
    REQUIRE(dnd::models::cpu_supports(dnd::models::best_instruction_set()));
    for (const auto& [in, out] : {std::pair<int64_t, int64_t>{256, 768}, {1024, 256}, {37, 19}, {5, 3}, {16, 4}}) {
      const auto weight = torch::randn({out, in}), bias = torch::randn({out});
      // Sums of `in` products of unit normals in another order than BLAS's: ~1e-6 relative to sqrt(in).
      const double tolerance = 1e-5 * std::sqrt(static_cast<double>(in));
      for (const int64_t rows : {1, 2, 3, 5, 6, 7, 13, 16}) {
        const auto x = torch::randn({1, rows, in});
        REQUIRE(dnd::models::few_rows_linear_applies(x, weight, bias));
        const auto expected = torch::nn::functional::linear(x, weight, bias);
        const auto expected_no_bias = torch::nn::functional::linear(x, weight);
        CHECK(max_abs_diff(dnd::models::linear_for_inference(x, weight, bias), expected) <= tolerance);
        for (const auto set : sets) {
          INFO("in " << in << " out " << out << " rows " << rows << " instruction set " << static_cast<int>(set));
          CHECK(max_abs_diff(dnd::models::few_rows_linear(x, weight, bias, set), expected) <= tolerance);
          CHECK(max_abs_diff(dnd::models::few_rows_linear(x, weight, {}, set), expected_no_bias) <= tolerance);
        }
      }
    }
    CHECK_THROWS_WITH(dnd::models::few_rows_linear(torch::randn({17, 32}), torch::randn({8, 32}), {},
                                                   InstructionSet::kBaseline),
                      Catch::Contains("at most 16 rows"));
    const auto weight = torch::randn({8, 32}), bias = torch::randn({8});
    CHECK_FALSE(dnd::models::few_rows_linear_applies(torch::randn({17, 32}), weight, bias));  // BLAS's size
    CHECK_FALSE(dnd::models::few_rows_linear_applies(torch::randn({32, 2}).t(), weight, bias));  // strided
    CHECK_FALSE(dnd::models::few_rows_linear_applies(torch::randn({2, 32}, torch::kFloat64), weight, bias));
    const auto many = torch::randn({40, 32});  // falls back to F::linear
    CHECK(max_abs_diff(dnd::models::linear_for_inference(many, weight, bias),
                       torch::nn::functional::linear(many, weight, bias)) == 0);
  }
  SECTION("linear_for_inference records no gradient: with grad mode on it is F::linear") {
    const auto x = torch::randn({2, 32}, torch::requires_grad()), weight = torch::randn({8, 32});
    CHECK_FALSE(dnd::models::few_rows_linear_applies(x, weight, {}));
    CHECK(dnd::models::linear_for_inference(x, weight, {}).requires_grad());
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
  SECTION("pointwise_conv_for_inference equals conv2d at EfficientNet-B0's 1x1 shapes, batches 1 and 4") {
    // (pixels per side, C_in, C_out) of B0's 1x1 convolutions on a 128 x 128 frame, and odd sizes.
    for (const auto& [side, in, out] : {std::tuple<int64_t, int64_t, int64_t>{64, 32, 16}, {64, 16, 96}, {32, 96, 24},
                                        {16, 144, 40}, {8, 672, 112}, {4, 1152, 320}, {4, 320, 1280}, {5, 7, 3}}) {
      for (const int64_t batch : {1, 4}) {
        const auto x = torch::randn({batch, in, side, side}).contiguous(at::MemoryFormat::ChannelsLast);
        const auto weight = torch::randn({out, in, 1, 1});
        const auto expected = torch::conv2d(x, weight);
        torch::NoGradGuard no_grad;
        const auto got = dnd::models::pointwise_conv_for_inference(x, weight);
        INFO(batch << " x " << side << " x " << side << " pixels, " << in << " -> " << out);
        CHECK(got.sizes() == expected.sizes());
        CHECK(got.is_contiguous(at::MemoryFormat::ChannelsLast));
        // float32 sums of up to 1152 unit products in another GEMM's blocks: within 2e-6 of the output's scale
        // (about sqrt(C_in) * 4; measured at most 1.2e-6 of it)
        CHECK(max_abs_diff(got, expected) <= 2e-6 * (1 + expected.abs().max().item<double>()));
      }
    }
    // Where it does not apply (grad mode on, the default layout) it is conv2d itself.
    const auto x = torch::randn({1, 24, 8, 8}), weight = torch::randn({40, 24, 1, 1});
    CHECK(torch::equal(dnd::models::pointwise_conv_for_inference(x, weight), torch::conv2d(x, weight)));
    torch::NoGradGuard no_grad;
    CHECK(torch::equal(dnd::models::pointwise_conv_for_inference(x, weight), torch::conv2d(x, weight)));
  }
  SECTION("depthwise_conv_for_inference equals F::pad + conv2d at EfficientNet-B0's depthwise shapes and odd ones, "
          "in every instruction set this CPU has, on a CoreTeam to the bit") {
    using dnd::models::InstructionSet;
    std::vector<InstructionSet> sets;
    for (const auto set : {InstructionSet::kBaseline, InstructionSet::kAvx2, InstructionSet::kAvx512})
      if (dnd::models::cpu_supports(set)) sets.push_back(set);
    struct Case {
      int64_t channels, height, width, kernel, stride;
      std::vector<int64_t> padding;  // left, right, top, bottom
    };
    // B0's 16 depthwise layers on a 128 x 128 frame (stride 2 with its asymmetric "same" padding), then odd maps:
    // non-square, odd sizes at stride 2, no padding, one output column, 1 x 1 outputs.
    const std::vector<Case> cases = {
        {32, 64, 64, 3, 1, {1, 1, 1, 1}},   {96, 64, 64, 3, 2, {0, 1, 0, 1}},  {144, 32, 32, 3, 1, {1, 1, 1, 1}},
        {144, 32, 32, 5, 2, {1, 2, 1, 2}},  {240, 16, 16, 5, 1, {2, 2, 2, 2}}, {240, 16, 16, 3, 2, {0, 1, 0, 1}},
        {480, 8, 8, 3, 1, {1, 1, 1, 1}},    {480, 8, 8, 5, 1, {2, 2, 2, 2}},   {672, 8, 8, 5, 1, {2, 2, 2, 2}},
        {672, 8, 8, 5, 2, {1, 2, 1, 2}},    {1152, 4, 4, 5, 1, {2, 2, 2, 2}},  {1152, 4, 4, 3, 1, {1, 1, 1, 1}},
        {48, 7, 13, 3, 2, {0, 1, 0, 1}},    {16, 9, 9, 5, 2, {1, 2, 1, 2}},    {64, 11, 6, 5, 1, {0, 0, 0, 0}},
        {16, 5, 5, 5, 1, {0, 0, 2, 2}},     {32, 3, 3, 3, 2, {0, 0, 0, 0}},    {80, 6, 19, 3, 1, {2, 0, 1, 2}}};
    dnd::CoreTeam team(2);
    for (const auto& c : cases) {
      for (const int64_t batch : {1, 3}) {
        const auto x = torch::randn({batch, c.channels, c.height, c.width}).contiguous(at::MemoryFormat::ChannelsLast);
        const auto weight = torch::randn({c.channels, 1, c.kernel, c.kernel});
        namespace F = torch::nn::functional;
        const auto expected = F::conv2d(F::pad(x, F::PadFuncOptions(c.padding)), weight,
                                        F::Conv2dFuncOptions().stride(c.stride).groups(c.channels));
        torch::NoGradGuard no_grad;
        REQUIRE(dnd::models::depthwise_conv_applies(x, weight, c.stride, c.padding));
        dnd::models::DepthwiseTaps taps;
        const auto got = dnd::models::depthwise_conv_for_inference(x, weight, taps, c.stride, c.padding);
        INFO(batch << " x " << c.channels << " x " << c.height << " x " << c.width << ", kernel " << c.kernel
                   << ", stride " << c.stride);
        REQUIRE(got.sizes() == expected.sizes());
        CHECK(got.is_contiguous(at::MemoryFormat::ChannelsLast));
        // float32 sums of 9 or 25 unit products (an output's scale about 5), in tap order from zero as oneDNN
        // forms them; the baseline's separate multiply and add round once more per tap: within 1e-6 of the scale.
        const double tolerance = 1e-6 * (1 + expected.abs().max().item<double>());
        CHECK(max_abs_diff(got, expected) <= tolerance);
        for (const auto set : sets) {
          INFO("instruction set " << static_cast<int>(set));
          CHECK(max_abs_diff(dnd::models::depthwise_conv(x, weight, taps.of(weight), c.stride, c.padding, set),
                             expected) <= tolerance);
        }
        // At batch 1 a current team's ranks share the output rows, each output computed as alone.
        const int64_t jobs = team.jobs();
        const dnd::CoreTeam::Use use(&team);
        CHECK(torch::equal(dnd::models::depthwise_conv_for_inference(x, weight, taps, c.stride, c.padding), got));
        CHECK(team.jobs() == jobs + (batch == 1 ? 1 : 0));
      }
    }
    // A batch at two intra-op threads (its rows shared, across samples) gives each output to the bit what one
    // thread gives.
    {
      torch::NoGradGuard no_grad;
      // 3 x 40 rows of 40 x 32 outputs: the pass's chunks of at least 32,768 outputs are 25 rows.
      const auto x = torch::randn({3, 32, 40, 40}).contiguous(at::MemoryFormat::ChannelsLast);
      const auto weight = torch::randn({32, 1, 3, 3});
      const std::vector<int64_t> padding{1, 1, 1, 1};
      dnd::models::DepthwiseTaps taps;
      const auto one = dnd::models::depthwise_conv_for_inference(x, weight, taps, 1, padding);
      const int threads = at::get_num_threads();
      at::set_num_threads(2);
      const auto two = dnd::models::depthwise_conv_for_inference(x, weight, taps, 1, padding);
      at::set_num_threads(threads);
      CHECK(torch::equal(one, two));
    }
    // The taps follow the weight: an in-place change (an optimiser step, a checkpoint load) rearranges them again.
    const auto x = torch::randn({1, 32, 8, 8}).contiguous(at::MemoryFormat::ChannelsLast);
    const auto weight = torch::randn({32, 1, 3, 3});
    const std::vector<int64_t> same{1, 1, 1, 1};
    torch::NoGradGuard no_grad;
    dnd::models::DepthwiseTaps taps;
    const auto before = dnd::models::depthwise_conv_for_inference(x, weight, taps, 1, same);
    weight.mul_(-2.0);
    const auto after = dnd::models::depthwise_conv_for_inference(x, weight, taps, 1, same);
    CHECK(max_abs_diff(after, torch::nn::functional::conv2d(
                                  x, weight, torch::nn::functional::Conv2dFuncOptions().padding(1).groups(32))) <= 1e-5);
    CHECK(max_abs_diff(after, before * -2.0) <= 1e-5);
    // Where it does not apply, and the error that says why.
    CHECK_FALSE(dnd::models::depthwise_conv_applies(torch::randn({1, 24, 8, 8}).contiguous(at::MemoryFormat::ChannelsLast),
                                                    torch::randn({24, 1, 3, 3}), 1, same));  // not 16 | C
    CHECK_FALSE(dnd::models::depthwise_conv_applies(torch::randn({1, 32, 8, 8}), weight, 1, same));  // layout
    CHECK_FALSE(dnd::models::depthwise_conv_applies(x, torch::randn({32, 1, 7, 7}), 1, {3, 3, 3, 3}));  // 7 x 7
    CHECK_FALSE(dnd::models::depthwise_conv_applies(x, weight, 3, same));                               // stride 3
    CHECK_FALSE(dnd::models::depthwise_conv_applies(x, weight, 1, {3, 1, 1, 1}));                       // pad >= k
    CHECK_THROWS_WITH(dnd::models::depthwise_conv_for_inference(x, weight, taps, 3, same),
                      Catch::Contains("stride 1 or 2") && Catch::Contains("stride 3"));
    {
      torch::AutoGradMode grad(true);
      CHECK_FALSE(dnd::models::depthwise_conv_applies(x, weight, 1, same));
    }
  }
  SECTION("conv_for_inference equals conv2d; the small CNN in inference equals its modules' path") {
    struct Case {
      int64_t b, in, out, size, kernel, stride, padding;
    };
    for (const auto& k : {Case{1, 3, 32, 64, 3, 2, 1}, Case{1, 64, 128, 16, 3, 2, 1}, Case{3, 5, 7, 9, 3, 1, 1},
                          Case{2, 8, 16, 11, 5, 2, 2}}) {
      const auto x = map(k.b, k.in, k.size, k.size, 1, 0), weight = torch::randn({k.out, k.in, k.kernel, k.kernel});
      const auto expected = torch::conv2d(x.contiguous(), weight, {}, k.stride, k.padding);
      torch::NoGradGuard no_grad;
      const auto y = dnd::models::conv_for_inference(x, weight, k.stride, k.padding);
      CHECK(y.sizes() == expected.sizes());
      // Sums of in * kernel^2 unit products in another order: float rounding of sqrt(terms) units.
      CHECK(max_abs_diff(y, expected) <= 1e-6 * static_cast<double>(k.in * k.kernel * k.kernel));
    }
    // The pooling: per channel the mean and the expected x and y under the softmax over positions, as the
    // module's LibTorch ops compute them, in either layout, odd sizes, a single row and column.
    for (const auto& [b, c, h, w] : {std::tuple<int64_t, int64_t, int64_t, int64_t>{2, 5, 3, 7}, {1, 128, 8, 8},
                                     {3, 4, 1, 6}, {1, 2, 5, 1}}) {
      const auto m = torch::randn({b, c, h, w}) * 3;
      const auto soft = torch::softmax(m.flatten(2), -1).view({b, c, h, w});
      const auto expected =
          torch::cat({m.mean({2, 3}), (soft.sum(2) * torch::linspace(-1, 1, w)).sum(-1),
                      (soft.sum(3) * torch::linspace(-1, 1, h)).sum(-1)}, 1);
      torch::NoGradGuard no_grad;
      for (const auto& input : {m, m.contiguous(at::MemoryFormat::ChannelsLast)}) {
        const auto got = dnd::models::spatial_soft_argmax_pool(input);
        INFO(b << " x " << c << " x " << h << " x " << w);
        CHECK(got.sizes() == expected.sizes());
        CHECK(max_abs_diff(got, expected) <= 1e-6 * (1 + expected.abs().max().item<double>()));
      }
    }
    CHECK_THROWS_WITH(dnd::models::spatial_soft_argmax_pool(torch::randn({1, 2, 3, 3}, torch::requires_grad())),
                      Catch::Matchers::Contains("no grad mode"));
    dnd::models::SmallCnnEncoder net(3, std::vector<int64_t>{32, 64, 128});
    net->eval();
    for (const int64_t batch : {1, 2, 8}) {
      const auto images = torch::rand({batch, 3, 64, 64});
      net->inference_kernels = false;
      const auto modules = [&] {
        torch::NoGradGuard no_grad;
        return net->forward_pooled(images);
      }();
      CHECK(torch::equal(net->forward_pooled(images).detach(), modules));  // grad mode on: the modules
      net->inference_kernels = true;
      CHECK(torch::equal(net->forward_pooled(images).detach(), modules));
      torch::NoGradGuard no_grad;
      const auto kernels = net->forward_pooled(images);
      CHECK(kernels.sizes() == modules.sizes());
      CHECK(max_abs_diff(kernels, modules) > 0);  // the kernels ran
      CHECK(max_abs_diff(kernels, modules) <= 1e-5 * (1 + modules.abs().max().item<double>()));
    }
  }
  SECTION("GroupNorm + Swish and the gated projection recomputed for training: the modules' values and "
          "gradients to the bit") {
    struct Case {
      int64_t b, c, h, w;
      bool channels_last;
    };
    // An MBConv block's expanded maps at 128 px (96 x 64 x 64, 240 x 16 x 16), odd sizes, the head's 1280.
    for (const auto& k : {Case{3, 96, 64, 64, false}, Case{2, 240, 16, 16, false}, Case{2, 48, 7, 5, false},
                          Case{2, 1280, 4, 4, false}, Case{2, 96, 9, 9, true}}) {
      auto norm = dnd::models::efficientnet_group_norm(k.c);
      {
        torch::NoGradGuard no_grad;
        norm->weight.uniform_(0.5, 2);
        norm->bias.uniform_(-1, 1);
      }
      auto x = torch::randn({k.b, k.c, k.h, k.w}) * 3 + 1;
      if (k.channels_last) x = x.contiguous(at::MemoryFormat::ChannelsLast);
      const auto upstream = torch::randn({k.b, k.c, k.h, k.w});
      auto gradients = [&](bool recomputed) {
        const auto input = x.detach().requires_grad_();
        norm->zero_grad();
        const auto y = recomputed ? dnd::models::group_norm_swish_recomputed(input, norm)
                                  : torch::silu(norm->forward(input));
        (y * upstream).sum().backward();
        return std::vector<torch::Tensor>{y.detach(), input.grad(), norm->weight.grad().clone(),
                                          norm->bias.grad().clone()};
      };
      const auto modules = gradients(false), recomputed = gradients(true);
      INFO("shape " << x.sizes() << (k.channels_last ? " channels-last" : ""));
      for (size_t i = 0; i < modules.size(); ++i) {
        INFO("output, input, weight, bias gradient: " << i);
        CHECK(torch::equal(recomputed[i], modules[i]));
      }
    }
    // Only the input's gradient where the norm is frozen; double backward is refused.
    auto norm = dnd::models::efficientnet_group_norm(32);
    norm->weight.requires_grad_(false);
    norm->bias.requires_grad_(false);
    const auto input = torch::randn({2, 32, 5, 5}, torch::requires_grad());
    dnd::models::group_norm_swish_recomputed(input, norm).sum().backward();
    const auto expected = torch::autograd::grad({torch::silu(norm->forward(input)).sum()}, {input})[0];
    CHECK(torch::equal(input.grad(), expected));
    const auto y = dnd::models::group_norm_swish_recomputed(input, norm).sum();
    CHECK_THROWS_WITH(torch::autograd::grad({y}, {input}, {}, true, true),
                      Catch::Matchers::Contains("double backward"));

    // The squeeze-and-excitation's gated map into the projection: an MBConv block's shapes at 128 px.
    struct GatedCase {
      int64_t b, c, side, out;
    };
    for (const auto& k : {GatedCase{3, 96, 64, 24}, GatedCase{2, 240, 16, 40}, GatedCase{2, 1152, 4, 320},
                          GatedCase{2, 7, 5, 3}}) {
      const auto x = torch::randn({k.b, k.c, k.side, k.side}), gate = torch::rand({k.b, k.c, 1, 1});
      const auto weight = torch::randn({k.out, k.c, 1, 1}) * 0.1, upstream = torch::randn({k.b, k.out, k.side, k.side});
      auto gradients = [&](bool recomputed) {
        const auto xi = x.detach().requires_grad_(), gi = gate.detach().requires_grad_(),
                   wi = weight.detach().requires_grad_();
        const auto y = recomputed ? dnd::models::gated_pointwise_conv_recomputed(xi, gi, wi)
                                  : torch::conv2d(gi * xi, wi);
        (y * upstream).sum().backward();
        return std::vector<torch::Tensor>{y.detach(), xi.grad(), gi.grad(), wi.grad()};
      };
      const auto modules = gradients(false), recomputed = gradients(true);
      INFO("x " << x.sizes() << " -> " << k.out << " channels");
      for (size_t i = 0; i < modules.size(); ++i) {
        INFO("output, x, gate, weight gradient: " << i);
        CHECK(torch::equal(recomputed[i], modules[i]));
      }
    }
    CHECK_THROWS_WITH(dnd::models::gated_pointwise_conv_recomputed(torch::randn({2, 8, 4, 4}),
                                                                    torch::randn({2, 8}), torch::randn({4, 8, 1, 1})),
                      Catch::Matchers::Contains("gate (B, C, 1, 1)"));
  }
  SECTION("on a CoreTeam: 1x1 convolutions (by rows or output channels), GroupNorm + Swish, EfficientNet-B0") {
    dnd::CoreTeam team(2);
    // 8 x 8 pixels and up split by rows (odd counts: uneven shares), 4 x 4 by output channels.
    for (const auto& [side, in, out] : {std::tuple<int64_t, int64_t, int64_t>{9, 24, 40}, {8, 80, 480},
                                        {4, 1152, 321}}) {
      const auto x = torch::randn({1, in, side, side}).contiguous(at::MemoryFormat::ChannelsLast);
      const auto weight = torch::randn({out, in, 1, 1});
      const auto expected = torch::conv2d(x, weight);
      const int64_t jobs = team.jobs();
      torch::NoGradGuard no_grad;
      const dnd::CoreTeam::Use use(&team);
      const auto got = dnd::models::pointwise_conv_for_inference(x, weight);
      INFO(side << " x " << side << " pixels, " << in << " -> " << out);
      CHECK(team.jobs() == jobs + 1);
      CHECK(got.is_contiguous(at::MemoryFormat::ChannelsLast));
      // float32 sums of up to 1152 unit products in BLAS's blocks: 2e-6 of the output's scale (~34)
      CHECK(max_abs_diff(got, expected) <= 2e-6 * (1 + expected.abs().max().item<double>()));
    }
    // GroupNorm + Swish with the squeeze's channel means: the ranks share the rows of pixels (9 x 9: uneven).
    for (const auto& [side, channels, groups] : {std::tuple<int64_t, int64_t, int64_t>{64, 32, 8}, {9, 48, 8},
                                                 {4, 1280, 8}}) {
      torch::NoGradGuard no_grad;
      const auto x = map(1, channels, side, side, 2.0, 0.5);
      torch::nn::GroupNorm norm(torch::nn::GroupNormOptions(groups, channels));
      norm->weight.normal_(1.0, 0.2);
      norm->bias.normal_(0.0, 0.2);
      torch::Tensor expected_means, means;
      const auto expected = dnd::models::group_norm_swish(x, norm, true, &expected_means);
      const dnd::CoreTeam::Use use(&team);
      const auto got = dnd::models::group_norm_swish(x, norm, true, &means);
      INFO(side << " x " << side << " pixels, " << channels << " channels");
      CHECK(max_abs_diff(got, expected) <= 1e-6);
      CHECK(max_abs_diff(means, expected_means) <= 1e-6);
      CHECK(got.is_contiguous(at::MemoryFormat::ChannelsLast));
    }
    // The few-rows linear pass: the ranks share whole 16-float lines of the outputs, each value computed as
    // alone (the same bits); products under 2^17 multiply-adds stay on the caller.
    for (const auto& [rows, in, out, shared] :
         {std::tuple<int64_t, int64_t, int64_t, bool>{6, 256, 768, true}, {6, 1024, 256, true}, {3, 512, 100, true},
          {1, 1280, 256, true}, {1, 1152, 48, false}}) {
      torch::NoGradGuard no_grad;
      const auto x = torch::randn({rows, in}), weight = torch::randn({out, in}), bias = torch::randn({out});
      const auto alone = dnd::models::linear_for_inference(x, weight, bias);
      const int64_t jobs = team.jobs();
      const dnd::CoreTeam::Use use(&team);
      INFO(rows << " rows, " << in << " -> " << out);
      CHECK(torch::equal(dnd::models::linear_for_inference(x, weight, bias), alone));
      CHECK(team.jobs() == jobs + (shared ? 1 : 0));
    }
    dnd::models::EfficientNetB0 net;
    net->eval();
    const auto x = torch::randn({1, 3, 128, 128});
    torch::NoGradGuard no_grad;
    const auto alone = net->forward(x);
    const int64_t jobs = team.jobs();
    const dnd::CoreTeam::Use use(&team);
    const auto shared = net->forward(x);
    // 32 1x1 convolutions (15 expansions, 16 projections, the head), 16 depthwise convolutions and 49 GroupNorms
    // (the stem's, the head's, 15 after the expansions and 2 per block)
    CHECK(team.jobs() - jobs == 32 + 16 + 49);
    CHECK(max_abs_diff(shared, alone) <= 1e-5 * (1 + alone.abs().max().item<double>()));
    // A batch of 2 (or a gradient to record) runs as before.
    net->forward(torch::randn({2, 3, 64, 64}));
    CHECK(team.jobs() - jobs == 32 + 16 + 49);
  }
}
