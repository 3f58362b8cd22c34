#include "models/fast/unet_inference.h"

#include <c10/core/InferenceMode.h>
#include <torch/torch.h>

#include <algorithm>
#include <map>
#include <mutex>
#include <optional>
#include <sstream>
#include <string>

#include "models/fast/cpu_kernels.h"
#include "src/core/check.h"
#include "src/core/core_team.h"

namespace dnd::models {

namespace nn = torch::nn;
namespace F = torch::nn::functional;

namespace {

// A layer's dense matrix is used when it has at most this many entries (256 KiB of float32, which stays in
// a core's L2 cache) or at most kMaxDenseGrowth times as many entries as the layer's kernel.
constexpr int64_t kMaxDenseEntries = int64_t{1} << 16;
constexpr int64_t kMaxDenseGrowth = 4;

// y = x A^T + b over the rows of x (B, in); `bias` may be undefined. One matrix-vector product at batch 1:
// BLAS's GEMM packs A on every call, which costs several times the product itself when x has one row.
torch::Tensor affine_rows(const torch::Tensor& x, const torch::Tensor& matrix, const torch::Tensor& bias) {
  if (x.size(0) == 1) {
    const auto v = x.view({-1});
    return (bias.defined() ? at::addmv(bias, matrix, v) : at::mv(matrix, v)).unsqueeze(0);
  }
  return bias.defined() ? at::addmm(bias, x, matrix.t()) : at::mm(x, matrix.t());
}

// A parameter as the snapshot holds it: the parameter itself (differentiable) or a detached copy.
torch::Tensor held(const torch::Tensor& parameter, bool differentiable) {
  if (!parameter.defined() || differentiable) return parameter;
  return parameter.detach().clone();
}

// Whether autograd records ops on these tensors (the snapshot's fused CPU kernels are not differentiable).
bool tracked(const torch::Tensor& a, const torch::Tensor& b) {
  return at::GradMode::is_enabled() && (a.requires_grad() || (b.defined() && b.requires_grad()));
}

// `apply(x, weight, bias)` is a Conv1d-like layer (bias may be undefined). Its dense matrix for inputs of one
// length holds, at (input j, output i), one entry of the weight or zero. Where each entry goes depends on the
// layer's shape alone, so it is found once per shape (`key`) and kept: the layer is applied, in double, to the
// unit basis with every weight replaced by its flat index + 1. A snapshot then gathers its weights into the
// matrix, which is exact, cheap enough to rebuild every optimiser step, and differentiable.
using LayerFn = std::function<torch::Tensor(const torch::Tensor&, const torch::Tensor&, const torch::Tensor&)>;

struct Placement {
  int64_t out_channels = 0, out_length = 0;
  torch::Tensor source;  // (in * out) int64: the flat weight index of each matrix entry, numel() = zero;
                         // undefined where the matrix would be too large (the layer runs as itself)
};

const Placement& weight_placement(const std::string& key, const LayerFn& apply, const torch::Tensor& weight,
                                  int64_t channels, int64_t length) {
  static std::mutex mutex;
  static std::map<std::string, Placement> placements;
  const std::lock_guard<std::mutex> lock(mutex);
  const auto found = placements.find(key);
  if (found != placements.end()) return found->second;
  // Kept for differentiable snapshots too: made as normal tensors even where the first caller runs in
  // inference mode (autograd cannot save inference tensors).
  const c10::InferenceMode normal_tensors(false);
  const auto cpu = torch::TensorOptions().dtype(torch::kFloat64);
  Placement p;
  const auto shape = apply(torch::zeros({1, channels, length}, cpu), torch::zeros(weight.sizes(), cpu), {});
  p.out_channels = shape.size(1);
  p.out_length = shape.size(2);
  const int64_t numel = weight.numel(), in_features = channels * length;
  if (in_features * p.out_channels * p.out_length <= std::max(kMaxDenseEntries, kMaxDenseGrowth * numel)) {
    const auto basis = torch::eye(in_features, cpu).view({in_features, channels, length});
    const auto codes = apply(basis, torch::arange(1, numel + 1, cpu).view(weight.sizes()), {});
    const auto hits = apply(basis, torch::ones(weight.sizes(), cpu), {});  // weights per entry
    DND_CHECK(hits.le(1).all().item<bool>(), "UnetInference: layer ", key, " sums several weights into one "
              "entry of its matrix; it cannot be flattened by placement");
    const auto index = codes.round().to(torch::kInt64).reshape({-1});
    p.source = torch::where(index > 0, index - 1, torch::full_like(index, numel)).to(weight.device());
  }
  return placements.emplace(key, std::move(p)).first->second;
}

// The snapshot's form of a layer with these parameters: its matrix gathered from them (a copy of the weights
// either way, tracked by autograd where `differentiable`), or the layer itself on held() parameters.
UnetInference::FlatConv flatten_layer(const std::string& kind, const LayerFn& apply, const torch::Tensor& weight,
                                      const torch::Tensor& bias, int64_t channels, int64_t length,
                                      bool differentiable) {
  std::ostringstream key;
  key << kind << " weight " << weight.sizes() << " input " << channels << "x" << length << " on "
      << weight.device();
  const auto& placement = weight_placement(key.str(), apply, weight, channels, length);
  UnetInference::FlatConv flat;
  flat.out_channels = placement.out_channels;
  flat.out_length = placement.out_length;
  if (!placement.source.defined()) {
    flat.layer = [apply, w = held(weight, differentiable), b = held(bias, differentiable)](const torch::Tensor& x) {
      return apply(x, w, b);
    };
    return flat;
  }
  const auto w = differentiable ? weight : weight.detach();
  const auto b = differentiable || !bias.defined() ? bias : bias.detach();
  // Row j of `columns` is the layer's response to the j-th unit input (column j of the matrix).
  const int64_t in_features = channels * length, out_features = flat.out_channels * flat.out_length;
  const auto weights_and_zero = torch::cat({w.reshape({-1}), torch::zeros({1}, w.options())});
  flat.columns = weights_and_zero.index_select(0, placement.source).view({in_features, out_features});
  flat.bias = b.defined() ? b.repeat_interleave(flat.out_length) : torch::zeros({out_features}, w.options());
  return flat;
}

UnetInference::FlatConv flatten(const nn::Conv1d& conv, int64_t channels, int64_t length, bool differentiable) {
  const auto& o = conv->options;
  const auto apply = [o](const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias) {
    return F::conv1d(x, weight,
                     F::Conv1dFuncOptions()
                         .bias(bias)
                         .stride(o.stride())
                         .padding(o.padding())
                         .dilation(o.dilation())
                         .groups(o.groups()));
  };
  std::ostringstream kind;
  kind << "conv1d stride " << o.stride() << " padding ";
  if (const auto* p = c10::get_if<torch::ExpandingArray<1>>(&o.padding())) {
    kind << *p;
  } else {
    kind << "mode " << o.padding().index();  // valid or same
  }
  kind << " dilation " << o.dilation() << " groups " << o.groups();
  return flatten_layer(kind.str(), apply, conv->weight, conv->bias, channels, length, differentiable);
}

UnetInference::FlatConv flatten(const nn::ConvTranspose1d& conv, int64_t channels, int64_t length,
                                bool differentiable) {
  const auto& o = conv->options;
  const auto padding = c10::get<torch::ExpandingArray<1>>(o.padding());
  const auto apply = [o, padding](const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias) {
    return F::conv_transpose1d(x, weight,
                               F::ConvTranspose1dFuncOptions()
                                   .bias(bias)
                                   .stride(o.stride())
                                   .padding(padding)
                                   .output_padding(o.output_padding())
                                   .dilation(o.dilation())
                                   .groups(o.groups()));
  };
  std::ostringstream kind;
  kind << "conv_transpose1d stride " << o.stride() << " padding " << padding << " output_padding "
       << o.output_padding() << " dilation " << o.dilation() << " groups " << o.groups();
  return flatten_layer(kind.str(), apply, conv->weight, conv->bias, channels, length, differentiable);
}

UnetInference::NormMish norm_mish(const nn::GroupNorm& norm, bool differentiable) {
  UnetInference::NormMish n;
  n.groups = norm->options.num_groups();
  n.eps = norm->options.eps();
  n.weight = held(norm->weight, differentiable);
  n.bias = held(norm->bias, differentiable);
  return n;
}

// Conv1dBlock = Sequential(Conv1d, GroupNorm, Mish).
std::pair<UnetInference::FlatConv, UnetInference::NormMish> flatten(Conv1dBlockImpl& block, int64_t channels,
                                                                    int64_t length, bool differentiable) {
  return {flatten(nn::Conv1d(block.block->ptr<nn::Conv1dImpl>(0)), channels, length, differentiable),
          norm_mish(nn::GroupNorm(block.block->ptr<nn::GroupNormImpl>(1)), differentiable)};
}

}  // namespace

// The per-call work is a few dozen tiny ops, so each costs mostly its dispatch: views are kept to a minimum.
torch::Tensor UnetInference::FlatConv::operator()(const torch::Tensor& x) const {
  if (!columns.defined()) return layer ? layer(x) : x;
  const int64_t batch = x.size(0);
  if (batch == 1 && x.device().is_cpu() && x.scalar_type() == torch::kFloat32 && x.is_contiguous() &&
      !tracked(x, columns)) {
    // One product written straight into the output: no views, no dispatch.
    auto y = torch::empty({1, out_channels, out_length}, x.options());
    if (columns_float16.defined()) {
      const auto* half = reinterpret_cast<const uint16_t*>(columns_float16.data_ptr<at::Half>());
      affine_columns_float16(x.data_ptr<float>(), half, bias.data_ptr<float>(), y.data_ptr<float>(),
                             columns.size(0), columns.size(1));
    } else {
      affine_columns(x.data_ptr<float>(), columns.data_ptr<float>(), bias.data_ptr<float>(), y.data_ptr<float>(),
                     columns.size(0), columns.size(1));
    }
    return y;
  }
  const auto flat = x.is_contiguous() ? x.view({batch, -1}) : x.reshape({batch, -1});
  return affine_rows(flat, columns.t(), bias).view({batch, out_channels, out_length});
}

bool UnetInference::NormMish::fuses(const torch::Tensor& x) const {
  return x.device().is_cpu() && x.scalar_type() == torch::kFloat32 && x.is_contiguous() && weight.defined() &&
         bias.defined() && !tracked(x, weight);
}

torch::Tensor UnetInference::NormMish::operator()(torch::Tensor x, const FilmOffsets& film) const {
  if (fuses(x)) {
    group_norm_mish_(x, {groups, eps, weight, bias}, film);
    return x;
  }
  DND_CHECK(film.offsets == nullptr, "UnetInference: FiLM offsets are applied in the fused CPU kernel only");
  // native_group_norm: group_norm without its reshapes and checks (x is (B, C, L) here).
  auto y = std::get<0>(at::native_group_norm(x, weight, bias, x.size(0), x.size(1), x.size(2), groups, eps));
  return tracked(y, weight) ? at::mish(y) : at::mish_(y);
}

torch::Tensor UnetInference::Block::operator()(const torch::Tensor& x, const Film& film, int64_t k) const {
  const auto& offsets = film[static_cast<size_t>(film_index)];  // (K, B, W, 1)
  auto h = conv0(x);
  if (norm0.fuses(h) && offsets.device().is_cpu() && offsets.scalar_type() == torch::kFloat32 &&
      offsets.stride(2) == 1) {
    // GroupNorm, Mish and the FiLM of step k in one pass over h, the second GroupNorm and Mish in another.
    h = norm0(h, {offsets.data_ptr<float>() + k * offsets.stride(0), offsets.stride(1), film_scale});
    return norm1(conv1(h)).add_(residual(x));
  }
  h = norm0(h);
  const auto film_k = offsets[k];  // (B, W, 1)
  if (film_scale) {
    h = at::addcmul(film_k.narrow(1, out_channels, out_channels), film_k.narrow(1, 0, out_channels), h);
  } else {
    h.add_(film_k);
  }
  h = norm1(conv1(h));
  return h.add_(residual(x));
}

// The forward at batch 1 as steps that every rank of a CoreTeam runs on its own share of the outputs. A step
// is one layer (a flattened convolution), optionally followed by its GroupNorm + Mish (+ FiLM) and by the
// residual of its block; it reads whole buffers written by earlier steps and writes its share into one or two
// buffers (the second: the concatenation of an up level's input with its skip). A rank accumulates its share
// in its own scratch and copies it out at the end: stores into lines that the other core has just read cost
// a round trip each. The ranks meet after every step.
namespace {

// One rank's share of a flattened layer for UnetInference's team forward: outputs [begin, end).
struct TeamPart {
  torch::Tensor columns;  // (in, end - begin) contiguous: columns[:, begin:end] of the layer
  torch::Tensor columns_float16;  // (in, end - begin) kHalf: the same share of the layer's float16 columns,
                                  // where it has them
  int64_t begin = 0, end = 0;
};
struct TeamLayer {
  int64_t in = 0;
  torch::Tensor bias;            // (out) contiguous
  std::vector<TeamPart> parts;  // per rank
};

}  // namespace

struct UnetInference::TeamPlan {
  struct Target {
    int buffer = 0;
    int64_t offset = 0;
  };
  struct Step {
    TeamLayer layer;
    int input = 0;
    bool norm = false;
    GroupNormRows norm_rows;
    std::vector<std::pair<int64_t, int64_t>> groups;  // per rank: [first, last) of norm_rows' groups
    int film_index = -1;                              // the block's FiLM (norm only), -1 none
    bool film_scale = false;
    bool residual = false;  // add the block's residual: residual_layer of residual_input, or the input itself
    bool residual_identity = false;
    TeamLayer residual_layer;
    int residual_input = 0;
    std::vector<Target> targets;
  };
  std::vector<Step> steps;
  std::vector<std::vector<float>> buffers;
  int input_buffer = 0, output_buffer = 0;
  int64_t max_out = 0;
  std::vector<std::vector<float>> scratch;  // per rank: output, residual, 4 x GroupNorm's maps
  std::mutex busy;  // held by the forward that uses the buffers; another forward at once goes layer by layer
};

namespace {

// Rank r's share of `units` equal units (GroupNorm groups or channels): [r units / size, (r + 1) units / size).
std::pair<int64_t, int64_t> share(int64_t units, int rank, int size) {
  return {units * rank / size, units * (rank + 1) / size};
}

TeamLayer team_layer(const UnetInference::FlatConv& conv,
                                          const std::vector<std::pair<int64_t, int64_t>>& ranges) {
  DND_CHECK(conv.columns.defined(), "UnetInference::use_team: a layer of ", conv.out_channels, " x ",
            conv.out_length, " outputs runs as itself (its matrix would be too large); the team needs every "
            "layer flattened");
  TeamLayer layer;
  layer.in = conv.columns.size(0);
  layer.bias = conv.bias.contiguous();
  for (const auto& [begin, end] : ranges) {
    const auto part = [&](const torch::Tensor& m) {
      return m.defined() ? m.narrow(1, begin, end - begin).contiguous() : torch::Tensor();
    };
    layer.parts.push_back({part(conv.columns), part(conv.columns_float16), begin, end});
  }
  return layer;
}

// One rank's share of a layer into `y`: y = bias[begin:end] + columns[:, begin:end]^T x.
void apply_part(const TeamLayer& layer, int rank, const float* x, float* y) {
  const auto& part = layer.parts[static_cast<size_t>(rank)];
  const int64_t n = part.end - part.begin;
  if (n == 0) return;
  if (part.columns_float16.defined()) {
    affine_columns_float16(x, reinterpret_cast<const uint16_t*>(part.columns_float16.data_ptr<at::Half>()),
                           layer.bias.data_ptr<float>() + part.begin, y, layer.in, n);
    return;
  }
  affine_columns(x, part.columns.data_ptr<float>(), layer.bias.data_ptr<float>() + part.begin, y, layer.in, n);
}

}  // namespace

void UnetInference::use_team(std::shared_ptr<CoreTeam> team) {
  if (!team) {
    team_.reset();
    team_plan_.reset();
    return;
  }
  DND_CHECK(!differentiable_, "UnetInference::use_team: a differentiable snapshot runs through autograd, not a team");
  DND_CHECK(step_film_.device().is_cpu() && step_film_.scalar_type() == torch::kFloat32,
            "UnetInference::use_team: the snapshot must be float32 on the CPU, it is ", step_film_.scalar_type(),
            " on ", step_film_.device());
  const int size = team->size();
  auto plan = std::make_shared<TeamPlan>();
  const auto new_buffer = [&](int64_t values) {
    plan->buffers.emplace_back(static_cast<size_t>(values));
    return static_cast<int>(plan->buffers.size() - 1);
  };
  const auto ranges_of = [&](int64_t units, int64_t unit_values) {
    std::vector<std::pair<int64_t, int64_t>> ranges;
    for (int r = 0; r < size; ++r) {
      const auto [first, last] = share(units, r, size);
      ranges.emplace_back(first * unit_values, last * unit_values);
    }
    return ranges;
  };
  // A layer alone (split by output channels), or with its GroupNorm + Mish (split by groups).
  const auto add_step = [&](int input, const FlatConv& conv, const NormMish* norm) {
    TeamPlan::Step step;
    step.input = input;
    const int64_t out = conv.out_channels * conv.out_length;
    if (norm) {
      DND_CHECK(conv.out_channels % norm->groups == 0, "UnetInference::use_team: ", conv.out_channels,
                " channels in ", norm->groups, " groups");
      step.norm = true;
      step.norm_rows = {conv.out_channels, conv.out_length, norm->groups, norm->eps, norm->weight.data_ptr<float>(),
                        norm->bias.data_ptr<float>()};
      for (int r = 0; r < size; ++r) step.groups.push_back(share(norm->groups, r, size));
      step.layer = team_layer(conv, ranges_of(norm->groups, out / norm->groups));
    } else {
      step.layer = team_layer(conv, ranges_of(conv.out_channels, conv.out_length));
    }
    step.targets.push_back({new_buffer(out), 0});
    plan->max_out = std::max(plan->max_out, out);
    plan->steps.push_back(std::move(step));
    return static_cast<int>(plan->steps.size() - 1);
  };
  const auto step_at = [&](int index) -> TeamPlan::Step& { return plan->steps[static_cast<size_t>(index)]; };
  const auto output_of = [&](int index) { return step_at(index).targets.front().buffer; };
  const auto add_block = [&](int input, const Block& block) {
    const int first = add_step(input, block.conv0, &block.norm0);
    step_at(first).film_index = static_cast<int>(block.film_index);
    step_at(first).film_scale = block.film_scale;
    auto& second = step_at(add_step(output_of(first), block.conv1, &block.norm1));
    second.residual = true;
    second.residual_input = input;
    second.residual_identity = !block.residual.columns.defined();
    if (!second.residual_identity) {
      std::vector<std::pair<int64_t, int64_t>> ranges;
      for (const auto& part : second.layer.parts) ranges.emplace_back(part.begin, part.end);
      second.residual_layer = team_layer(block.residual, ranges);
    }
    return static_cast<int>(plan->steps.size() - 1);
  };

  plan->input_buffer = new_buffer(input_dim_ * horizon_);
  int h = plan->input_buffer;
  std::vector<int> skip_steps;
  for (size_t i = 0; i < down_blocks_.size(); ++i) {
    int last = -1;
    for (const auto& block : down_blocks_[i]) {
      last = add_block(h, block);
      h = output_of(last);
    }
    skip_steps.push_back(last);
    if (i < downsample_.size()) h = output_of(add_step(h, downsample_[i], nullptr));
  }
  int last = -1;
  for (const auto& block : mid_blocks_) {
    last = add_block(h, block);
    h = output_of(last);
  }
  for (size_t j = 0; j < up_blocks_.size(); ++j) {
    // The level's input is [h, skip] side by side: both producers also write their outputs there.
    auto& skip = step_at(skip_steps[skip_steps.size() - 1 - j]);
    auto& producer = step_at(last);
    const int64_t h_values = static_cast<int64_t>(plan->buffers[static_cast<size_t>(h)].size());
    const int64_t skip_values =
        static_cast<int64_t>(plan->buffers[static_cast<size_t>(skip.targets.front().buffer)].size());
    const int joined = new_buffer(h_values + skip_values);
    producer.targets.push_back({joined, 0});
    skip.targets.push_back({joined, h_values});
    h = joined;
    for (const auto& block : up_blocks_[j]) {
      last = add_block(h, block);
      h = output_of(last);
    }
    last = add_step(h, upsample_[j], nullptr);
    h = output_of(last);
  }
  h = output_of(add_step(h, final_conv0_, &final_norm_));
  plan->output_buffer = output_of(add_step(h, final_conv1_, nullptr));
  for (int r = 0; r < size; ++r) plan->scratch.emplace_back(static_cast<size_t>(6 * plan->max_out));
  team_plan_ = std::move(plan);
  team_ = std::move(team);
}

torch::Tensor UnetInference::team_forward(const torch::Tensor& x, int64_t k, const Film& film) const {
  auto& plan = *team_plan_;
  std::vector<const float*> film_rows;
  for (const auto& offsets : film) {
    DND_CHECK(offsets.device().is_cpu() && offsets.scalar_type() == torch::kFloat32 && offsets.size(1) == 1 &&
                  offsets.stride(2) == 1,
              "UnetInference: the team's forward needs float32 CPU FiLM offsets of batch 1 from condition()");
    film_rows.push_back(offsets.data_ptr<float>() + k * offsets.stride(0));
  }
  // (1, H, D) -> the (D, H) layout of the layers.
  const auto in = x.contiguous();
  const float* in_values = in.data_ptr<float>();
  float* first = plan.buffers[static_cast<size_t>(plan.input_buffer)].data();
  for (int64_t t = 0; t < horizon_; ++t) {
    for (int64_t d = 0; d < input_dim_; ++d) first[d * horizon_ + t] = in_values[t * input_dim_ + d];
  }
  team_->run([&](int rank) {
    float* scratch = plan.scratch[static_cast<size_t>(rank)].data();
    float* y = scratch;
    float* residual = scratch + plan.max_out;
    float* maps = scratch + 2 * plan.max_out;
    for (const auto& step : plan.steps) {
      const auto& part = step.layer.parts[static_cast<size_t>(rank)];
      const int64_t n = part.end - part.begin;
      apply_part(step.layer, rank, plan.buffers[static_cast<size_t>(step.input)].data(), y);
      if (n > 0 && step.norm) {
        const auto [first_group, last_group] = step.groups[static_cast<size_t>(rank)];
        group_norm_mish_groups(y, step.norm_rows, first_group, last_group,
                               step.film_index >= 0 ? film_rows[static_cast<size_t>(step.film_index)] : nullptr,
                               step.film_scale, maps);
      }
      if (n > 0 && step.residual) {
        const float* source = plan.buffers[static_cast<size_t>(step.residual_input)].data();
        if (step.residual_identity) {
          for (int64_t i = 0; i < n; ++i) y[i] += source[part.begin + i];
        } else {
          apply_part(step.residual_layer, rank, source, residual);
          for (int64_t i = 0; i < n; ++i) y[i] += residual[i];
        }
      }
      for (const auto& target : step.targets) {
        std::copy(y, y + n, plan.buffers[static_cast<size_t>(target.buffer)].data() + target.offset + part.begin);
      }
      team_->barrier();
    }
  });
  // The last layer's (D, H) -> (1, H, D).
  auto out = torch::empty({1, horizon_, input_dim_}, x.options());
  float* out_values = out.data_ptr<float>();
  const float* last = plan.buffers[static_cast<size_t>(plan.output_buffer)].data();
  for (int64_t t = 0; t < horizon_; ++t) {
    for (int64_t d = 0; d < input_dim_; ++d) out_values[t * input_dim_ + d] = last[d * horizon_ + t];
  }
  return out;
}

UnetInference::UnetInference(ConditionalUnet1DImpl& unet, int64_t horizon, int64_t num_steps, bool differentiable)
    : horizon_(horizon),
      num_steps_(num_steps),
      input_dim_(unet.options.input_dim),
      global_cond_dim_(unet.options.global_cond_dim),
      differentiable_(differentiable) {
  const auto& o = unet.options;
  DND_CHECK(num_steps >= 1, "UnetInference: num_steps must be >= 1, got ", num_steps);
  const int64_t factor = int64_t{1} << (o.down_dims.size() - 1);
  DND_CHECK(horizon >= 1 && horizon % factor == 0, "UnetInference: horizon ", horizon,
            " is not divisible by ", factor, " for ", o.down_dims.size(), " levels");
  std::optional<torch::NoGradGuard> no_grad;
  if (!differentiable) no_grad.emplace();
  const auto options = unet.parameters().front().options();

  // FiLM: Linear(Mish([e_k, c])) = W_step Mish(e_k) + b + W_cond Mish(c), stacked over all blocks.
  std::vector<torch::Tensor> step_weights, cond_weights, film_biases;
  int64_t film_width = 0;
  const int64_t step_dim = o.step_embed_dim;
  auto make_block = [&](ConditionalResidualBlock1DImpl& b, int64_t channels, int64_t length) {
    Block block;
    std::tie(block.conv0, block.norm0) =
        flatten(*b.blocks[0]->as<Conv1dBlock>(), channels, length, differentiable);
    std::tie(block.conv1, block.norm1) = flatten(*b.blocks[1]->as<Conv1dBlock>(), block.conv0.out_channels,
                                                 block.conv0.out_length, differentiable);
    if (b.residual_conv) block.residual = flatten(b.residual_conv, channels, length, differentiable);
    block.out_channels = b.out_channels;
    block.film_scale = b.cond_predict_scale;
    block.film_index = static_cast<int64_t>(film_offsets_.size());
    film_offsets_.push_back(film_width);
    const auto linear = b.cond_encoder->ptr<nn::LinearImpl>(1);
    step_weights.push_back(linear->weight.narrow(1, 0, step_dim));
    cond_weights.push_back(linear->weight.narrow(1, step_dim, o.global_cond_dim));
    film_biases.push_back(linear->bias);
    film_width += linear->weight.size(0);
    return block;
  };

  int64_t length = horizon;
  for (const auto& level_module : *unet.down_modules) {
    auto& level = *level_module->as<nn::ModuleList>();
    auto& first = *level[0]->as<ConditionalResidualBlock1D>();
    auto& second = *level[1]->as<ConditionalResidualBlock1D>();
    const int64_t in_channels =
        first.blocks[0]->as<Conv1dBlock>()->block->ptr<nn::Conv1dImpl>(0)->options.in_channels();
    down_blocks_.push_back(
        {make_block(first, in_channels, length), make_block(second, first.out_channels, length)});
    if (auto down = level[2]->as<Downsample1d>()) {
      downsample_.push_back(flatten(down->conv, second.out_channels, length, differentiable));
      length = downsample_.back().out_length;
    }
  }
  for (const auto& block : *unet.mid_modules) {
    auto& b = *block->as<ConditionalResidualBlock1D>();
    mid_blocks_.push_back(make_block(b, b.out_channels, length));
  }
  int64_t channels = mid_blocks_.back().out_channels;
  for (size_t j = 0; j < unet.up_modules->size(); ++j) {
    auto& level = *unet.up_modules[j]->as<nn::ModuleList>();
    auto& first = *level[0]->as<ConditionalResidualBlock1D>();
    auto& second = *level[1]->as<ConditionalResidualBlock1D>();
    const int64_t skip_channels = down_blocks_[down_blocks_.size() - 1 - j].back().out_channels;
    up_blocks_.push_back({make_block(first, channels + skip_channels, length),
                          make_block(second, first.out_channels, length)});
    upsample_.push_back(flatten(level[2]->as<Upsample1d>()->conv, second.out_channels, length, differentiable));
    channels = upsample_.back().out_channels;
    length = upsample_.back().out_length;
  }
  DND_CHECK(length == horizon, "UnetInference: the up path ends at length ", length, ", not ", horizon);
  std::tie(final_conv0_, final_norm_) =
      flatten(*unet.final_conv[0]->as<Conv1dBlock>(), channels, length, differentiable);
  final_conv1_ = flatten(nn::Conv1d(unet.final_conv->ptr<nn::Conv1dImpl>(1)), final_conv0_.out_channels, length,
                         differentiable);

  const auto steps = torch::arange(num_steps, options.dtype(torch::kInt64));
  const auto step_embedding = at::mish(unet.diffusion_step_encoder->forward(steps));  // (K, step_dim)
  step_film_ = at::addmm(torch::cat(film_biases), step_embedding, torch::cat(step_weights).t());
  cond_matrix_ = torch::cat(cond_weights).contiguous();
  if (plan_applies()) use_team(std::make_shared<CoreTeam>(1));
}

std::vector<UnetInference::FlatConv*> UnetInference::flat_convs() {
  std::vector<FlatConv*> convs;
  const auto add_block = [&](Block& b) {
    for (FlatConv* c : {&b.conv0, &b.conv1, &b.residual}) convs.push_back(c);
  };
  for (auto* level : {&down_blocks_, &up_blocks_}) {
    for (auto& blocks : *level) {
      for (auto& b : blocks) add_block(b);
    }
  }
  for (auto& b : mid_blocks_) add_block(b);
  for (auto* convs_of : {&downsample_, &upsample_}) {
    for (auto& c : *convs_of) convs.push_back(&c);
  }
  convs.push_back(&final_conv0_);
  convs.push_back(&final_conv1_);
  return convs;
}

void UnetInference::use_float16_columns() {
  DND_CHECK(!differentiable_, "UnetInference::use_float16_columns: a differentiable snapshot trains its float32 "
            "weights; float16 columns are for the frozen one");
  for (FlatConv* conv : flat_convs()) {
    if (!conv->columns.defined() || conv->columns_float16.defined()) continue;
    conv->columns_float16 = conv->columns.to(torch::kHalf).contiguous();
    conv->columns = conv->columns_float16.to(torch::kFloat32);
  }
  if (team_) use_team(team_);  // the team's parts are copies of the columns
}

bool UnetInference::plan_applies() const {
  if (differentiable_ || !step_film_.device().is_cpu() || step_film_.scalar_type() != torch::kFloat32) return false;
  const auto flat = [](const FlatConv& conv) { return conv.columns.defined(); };
  const auto block_flat = [&](const Block& b) {
    return flat(b.conv0) && flat(b.conv1) && (flat(b.residual) || !b.residual.layer);
  };
  for (const auto* level : {&down_blocks_, &up_blocks_}) {
    for (const auto& blocks : *level) {
      if (!std::all_of(blocks.begin(), blocks.end(), block_flat)) return false;
    }
  }
  return std::all_of(mid_blocks_.begin(), mid_blocks_.end(), block_flat) &&
         std::all_of(downsample_.begin(), downsample_.end(), flat) &&
         std::all_of(upsample_.begin(), upsample_.end(), flat) && flat(final_conv0_) && flat(final_conv1_);
}

UnetInference::Film UnetInference::condition(const torch::Tensor& cond) const {
  return split_film(condition_part(cond).unsqueeze(0) + step_film_.unsqueeze(1));  // (K, B, F)
}

UnetInference::Film UnetInference::condition(const torch::Tensor& cond, const torch::Tensor& steps) const {
  const auto part = condition_part(cond);
  DND_CHECK(steps.dim() == 1 && steps.size(0) == cond.size(0) && steps.scalar_type() == torch::kInt64,
            "UnetInference::condition: steps must be int64 (", cond.size(0), ") like the batch of cond, got ",
            steps.sizes(), " ", steps.scalar_type());
  return split_film((part + step_film_.index_select(0, steps.to(step_film_.device()))).unsqueeze(0));  // (1, B, F)
}

torch::Tensor UnetInference::condition_part(const torch::Tensor& cond) const {
  DND_CHECK(cond.dim() == 2 && cond.size(1) == global_cond_dim_,
            "UnetInference::condition: cond must be (B, ", global_cond_dim_, "), got ", cond.sizes());
  return affine_rows(at::mish(cond), cond_matrix_, torch::Tensor());  // (B, F)
}

UnetInference::Film UnetInference::split_film(const torch::Tensor& offsets) const {
  const auto all = offsets.unsqueeze(-1);  // (K', B, F, 1)
  const int64_t total = step_film_.size(1);
  Film film;
  for (size_t i = 0; i < film_offsets_.size(); ++i) {
    const int64_t end = i + 1 < film_offsets_.size() ? film_offsets_[i + 1] : total;
    film.push_back(all.narrow(2, film_offsets_[i], end - film_offsets_[i]));
  }
  return film;
}

torch::Tensor UnetInference::forward(const torch::Tensor& x, int64_t k, const Film& film) const {
  DND_CHECK(x.dim() == 3 && x.size(1) == horizon_ && x.size(2) == input_dim_, "UnetInference: x must be (B, ",
            horizon_, ", ", input_dim_, "), got ", x.sizes());
  DND_CHECK(0 <= k && k < num_steps_, "UnetInference: step ", k, " outside [0, ", num_steps_, ")");
  DND_CHECK(film.size() == film_offsets_.size() && film.front().size(1) == x.size(0),
            "UnetInference: film must be condition(cond) for the batch of x (", x.size(0), ")");
  if (team_plan_ && x.size(0) == 1 && x.device().is_cpu() && x.scalar_type() == torch::kFloat32) {
    const std::unique_lock<std::mutex> plan_in_use(team_plan_->busy, std::try_to_lock);
    if (plan_in_use.owns_lock()) return team_forward(x, k, film);
  }
  auto h = x.transpose(1, 2).contiguous();  // (B, D, H)
  std::vector<torch::Tensor> skips;
  for (size_t i = 0; i < down_blocks_.size(); ++i) {
    for (const auto& block : down_blocks_[i]) h = block(h, film, k);
    skips.push_back(h);
    if (i < downsample_.size()) h = downsample_[i](h);
  }
  for (const auto& block : mid_blocks_) h = block(h, film, k);
  for (size_t j = 0; j < up_blocks_.size(); ++j) {
    h = torch::cat({h, skips[skips.size() - 1 - j]}, 1);
    for (const auto& block : up_blocks_[j]) h = block(h, film, k);
    h = upsample_[j](h);
  }
  return final_conv1_(final_norm_(final_conv0_(h))).transpose(1, 2);
}

}  // namespace dnd::models
