#include "models/fast/recomputed_activations.h"

#include <torch/csrc/autograd/custom_function.h>

#include <ATen/ExpandUtils.h>
#include <ATen/ops/convolution.h>
#include <ATen/ops/convolution_backward.h>
#include <ATen/ops/mul.h>
#include <ATen/ops/native_group_norm.h>
#include <ATen/ops/native_group_norm_backward.h>
#include <ATen/ops/silu.h>
#include <ATen/ops/silu_backward.h>

#include <array>
#include <vector>

#include "src/core/check.h"

namespace dnd::models {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

void refuse_double_backward(const char* what) {
  DND_CHECK(!torch::GradMode::is_enabled(), what, ": double backward (create_graph) is not supported");
}

// N, C and the size of the rest, as at::group_norm passes them to at::native_group_norm.
struct GroupNormShape {
  int64_t n, c, rest;
};
GroupNormShape group_norm_shape(const torch::Tensor& x) {
  return {x.size(0), x.size(1), x.numel() / (x.size(0) * x.size(1))};
}

struct GroupNormSwish : torch::autograd::Function<GroupNormSwish> {
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x, const torch::Tensor& weight,
                               const torch::Tensor& bias, int64_t groups, double eps) {
    const auto s = group_norm_shape(x);
    const auto input = x.contiguous(x.suggest_memory_format());
    auto [normed, mean, rstd] = at::native_group_norm(input, weight, bias, s.n, s.c, s.rest, groups, eps);
    ctx->save_for_backward({input, weight, bias, mean, rstd});
    ctx->saved_data["groups"] = groups;
    ctx->saved_data["eps"] = eps;
    return at::silu(normed);
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    refuse_double_backward("group_norm_swish_recomputed");
    const auto saved = ctx->get_saved_variables();
    const auto &input = saved[0], &weight = saved[1], &bias = saved[2], &mean = saved[3], &rstd = saved[4];
    const int64_t groups = ctx->saved_data["groups"].toInt();
    const double eps = ctx->saved_data["eps"].toDouble();
    const auto s = group_norm_shape(input);
    const auto normed =
        std::get<0>(at::native_group_norm(input, weight, bias, s.n, s.c, s.rest, groups, eps));
    const auto grad_normed = at::silu_backward(grads[0], normed);
    const std::array<bool, 3> mask{ctx->needs_input_grad(0), ctx->needs_input_grad(1), ctx->needs_input_grad(2)};
    // LibTorch 1.13's derivative hands GroupNorm's backward default-layout copies of both.
    auto [grad_x, grad_weight, grad_bias] = at::native_group_norm_backward(
        grad_normed.contiguous(), input.contiguous(), mean, rstd, weight, s.n, s.c, s.rest, groups, mask);
    return {grad_x, grad_weight, grad_bias, torch::Tensor(), torch::Tensor()};
  }
};

// The 1x1 convolution's fixed arguments, as at::conv2d passes them to at::convolution.
const std::vector<int64_t> kOnes{1, 1}, kZeros{0, 0};

struct GatedPointwiseConv : torch::autograd::Function<GatedPointwiseConv> {
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x, const torch::Tensor& gate,
                               const torch::Tensor& weight) {
    ctx->save_for_backward({x, gate, weight});
    return at::convolution(at::mul(gate, x), weight, {}, kOnes, kZeros, kOnes, false, kZeros, 1);
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    refuse_double_backward("gated_pointwise_conv_recomputed");
    const auto saved = ctx->get_saved_variables();
    const auto &x = saved[0], &gate = saved[1], &weight = saved[2];
    const bool product_grad = ctx->needs_input_grad(0) || ctx->needs_input_grad(1);
    auto [grad_product, grad_weight, grad_bias] =
        at::convolution_backward(grads[0], at::mul(gate, x), weight, c10::nullopt, kOnes, kZeros, kOnes, false,
                                 kZeros, 1, {product_grad, ctx->needs_input_grad(2), false});
    torch::Tensor grad_x, grad_gate;
    // The product's derivative, and the reduction autograd applies to the broadcast gate's.
    if (ctx->needs_input_grad(0)) grad_x = at::mul(grad_product, gate);
    if (ctx->needs_input_grad(1)) grad_gate = at::sum_to(at::mul(grad_product, x), gate.sizes());
    return {grad_x, grad_gate, grad_weight};
  }
};

}  // namespace

torch::Tensor group_norm_swish_recomputed(const torch::Tensor& x, const torch::nn::GroupNorm& norm) {
  const auto& o = norm->options;
  DND_CHECK(o.affine(), "group_norm_swish_recomputed: the GroupNorm must be affine");
  DND_CHECK(x.dim() >= 2 && x.size(1) == o.num_channels(), "group_norm_swish_recomputed: input must be (B, ",
            o.num_channels(), ", ...), got ", x.sizes());
  return GroupNormSwish::apply(x, norm->weight, norm->bias, o.num_groups(), o.eps());
}

torch::Tensor gated_pointwise_conv_recomputed(const torch::Tensor& x, const torch::Tensor& gate,
                                              const torch::Tensor& weight) {
  DND_CHECK(x.dim() == 4 && gate.dim() == 4 && gate.size(0) == x.size(0) && gate.size(1) == x.size(1) &&
                gate.size(2) == 1 && gate.size(3) == 1,
            "gated_pointwise_conv_recomputed: x must be (B, C, H, W) and gate (B, C, 1, 1), got ", x.sizes(),
            " and ", gate.sizes());
  DND_CHECK(weight.dim() == 4 && weight.size(1) == x.size(1) && weight.size(2) == 1 && weight.size(3) == 1,
            "gated_pointwise_conv_recomputed: weight must be (O, ", x.size(1), ", 1, 1), got ", weight.sizes());
  return GatedPointwiseConv::apply(x, gate, weight);
}

}  // namespace dnd::models
