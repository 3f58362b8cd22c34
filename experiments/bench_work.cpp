#include "experiments/bench_work.h"

#include <ATen/record_function.h>
#include <fmt/format.h>
#include <torch/torch.h>

#include <algorithm>
#include <cstring>
#include <memory>

#include "experiments/bench_timing.h"
#include "models/fast/cpu_kernels.h"
#include "src/core/check.h"

namespace dnd::experiments {
namespace {

enum class OpKind { kOther, kConvolution, kConvolutionBackward, kMatmul };

OpKind op_kind(const char* name) {
  if (std::strcmp(name, "aten::convolution") == 0) return OpKind::kConvolution;
  if (std::strcmp(name, "aten::convolution_backward") == 0) return OpKind::kConvolutionBackward;
  for (const char* m : {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm"}) {
    if (std::strcmp(name, m) == 0) return OpKind::kMatmul;
  }
  return OpKind::kOther;
}

// What is being counted on this thread, and whether a counted op is running (its inner ops are its own).
thread_local BenchWork* counting = nullptr;
thread_local int counted_depth = 0;

struct CountedOp : at::ObserverContext {
  OpKind kind = OpKind::kOther;
  // Convolutions, read from the inputs at the start (they are not kept for the end callback): multiply-adds
  // per output value (input channels of a group times kernel taps; per input value when transposed), and the
  // sizes the count needs.
  double taps = 0, input_values = 0, grad_output_values = 0;
  bool grouped = false, transposed = false;
};

double tensor_bytes(const c10::IValue& value) {
  if (!value.isTensor()) return 0;
  const auto& t = value.toTensor();
  return t.defined() ? static_cast<double>(t.numel()) * static_cast<double>(t.element_size()) : 0;
}

std::unique_ptr<at::ObserverContext> on_start(const at::RecordFunction& fn) {
  if (counting == nullptr || counted_depth > 0) return nullptr;
  const OpKind kind = op_kind(fn.name());
  if (kind == OpKind::kOther) return nullptr;
  ++counted_depth;
  auto op = std::make_unique<CountedOp>();
  op->kind = kind;
  const auto inputs = fn.inputs();
  double& bytes = kind == OpKind::kMatmul ? counting->matmul_bytes : counting->conv_bytes;
  for (const auto& v : inputs) bytes += tensor_bytes(v);
  if (kind == OpKind::kMatmul) {  // (a, b) or (bias, a, b): the last two are the factors
    const auto& a = inputs[inputs.size() == 2 ? 0 : 1].toTensor();
    const auto& b = inputs[inputs.size() == 2 ? 1 : 2].toTensor();
    const double batch = a.dim() == 3 ? static_cast<double>(a.size(0)) : 1.0;
    counting->matmul_flops += 2.0 * batch * static_cast<double>(a.size(-2)) * static_cast<double>(a.size(-1)) *
                              static_cast<double>(b.size(-1));
    return op;
  }
  // convolution(input, weight, bias, stride, padding, dilation, transposed, output_padding, groups);
  // convolution_backward(grad_output, input, weight, bias_sizes, stride, padding, dilation, transposed,
  // output_padding, groups, output_mask).
  const bool forward = kind == OpKind::kConvolution;
  const auto& input = inputs[forward ? 0 : 1].toTensor();
  const auto& weight = inputs[forward ? 1 : 2].toTensor();
  op->taps = static_cast<double>(weight.size(1));
  for (int64_t d = 2; d < weight.dim(); ++d) op->taps *= static_cast<double>(weight.size(d));
  op->input_values = static_cast<double>(input.numel());
  if (!forward) op->grad_output_values = static_cast<double>(inputs[0].toTensor().numel());
  op->transposed = inputs[forward ? 6 : 7].toBool();
  op->grouped = inputs[forward ? 8 : 9].toInt() > 1;
  return op;
}

void on_end(const at::RecordFunction& fn, at::ObserverContext* context) {
  if (context == nullptr) return;
  --counted_depth;
  if (counting == nullptr) return;
  const auto& op = *static_cast<CountedOp*>(context);
  double& bytes = op.kind == OpKind::kMatmul ? counting->matmul_bytes : counting->conv_bytes;
  for (const auto& v : fn.outputs()) bytes += tensor_bytes(v);
  if (op.kind == OpKind::kMatmul) return;
  double flops = 0;
  if (op.kind == OpKind::kConvolution) {
    const double outputs = fn.outputs().empty() ? 0.0 : static_cast<double>(fn.outputs()[0].toTensor().numel());
    flops = 2.0 * op.taps * (op.transposed ? op.input_values : outputs);
  } else {  // once per gradient computed (input, weight)
    const double per_gradient = 2.0 * op.taps * (op.transposed ? op.input_values : op.grad_output_values);
    for (size_t i = 0; i < 2 && i < fn.outputs().size(); ++i) {
      if (fn.outputs()[i].isTensor() && fn.outputs()[i].toTensor().defined()) flops += per_gradient;
    }
  }
  (op.grouped ? counting->depthwise_flops : counting->dense_flops) += flops;
}

}  // namespace

BenchWork count_work(const std::function<void()>& fn) {
  DND_CHECK(counting == nullptr, "count_work: already counting on this thread");
  BenchWork work;
  counting = &work;
  counted_depth = 0;
  const auto handle =
      at::addThreadLocalCallback(at::RecordFunctionCallback(on_start, on_end).needsInputs(true).needsOutputs(true));
  try {
    fn();
  } catch (...) {
    at::removeCallback(handle);
    counting = nullptr;
    throw;
  }
  at::removeCallback(handle);
  counting = nullptr;
  return work;
}

std::vector<BenchResult> machine_peak_rows(double min_seconds) {
  torch::InferenceMode inference;
  std::vector<BenchResult> rows;
  {
    constexpr int64_t n = 1024;
    const auto a = torch::randn({n, n}), b = torch::randn({n, n});
    rows.push_back(time_calls("peak_gemm_n1024", [&] { torch::mm(a, b); }, min_seconds));
    rows.back().work.matmul_flops = 2.0 * n * n * n;
  }
  {
    // The models' own pass (oneDNN's convolution through conv2d on a CPU where it does not apply).
    const auto x = torch::randn({1, 96, 64, 64}).contiguous(torch::MemoryFormat::ChannelsLast);
    const auto w = torch::randn({96, 1, 3, 3});
    const std::vector<int64_t> same{1, 1, 1, 1};
    models::DepthwiseTaps taps;
    const bool own = models::depthwise_conv_applies(x, w, 1, same);
    rows.push_back(time_calls(
        "peak_depthwise_3x3",
        [&] {
          if (own) {
            models::depthwise_conv_for_inference(x, w, taps, 1, same);
          } else {
            torch::conv2d(x, w, {}, 1, 1, 1, 96);
          }
        },
        min_seconds));
    rows.back().work.depthwise_flops = 2.0 * 96 * 64 * 64 * 9;
  }
  {
    const auto x = torch::randn({1, 64, 64, 64}).contiguous(torch::MemoryFormat::ChannelsLast);
    const auto w = torch::randn({64, 64, 3, 3}).contiguous(torch::MemoryFormat::ChannelsLast);
    rows.push_back(time_calls("peak_conv_3x3", [&] { torch::conv2d(x, w, {}, 1, 1); }, min_seconds));
    rows.back().work.dense_flops = 2.0 * 64 * 64 * 64 * 64 * 9;
  }
  for (const int64_t mib : {kCacheCopyMib, int64_t{256}}) {
    const int64_t floats = (mib << 20) / 2 / static_cast<int64_t>(sizeof(float));  // source and target: mib in all
    const auto source = torch::ones({floats});
    auto target = torch::empty({floats});
    rows.push_back(time_calls(fmt::format("peak_copy_{}mib", mib), [&] { target.copy_(source); }, min_seconds));
    rows.back().work.copy_bytes = 2.0 * static_cast<double>(floats) * sizeof(float);
  }
  return rows;
}

bool is_peak_row(const BenchResult& r) { return r.name.rfind("peak_", 0) == 0; }

MachinePeaks machine_peaks(const std::vector<BenchResult>& rows) {
  const auto rate = [&](const std::string& name, double BenchWork::*field) {  // per ms
    for (const auto& r : rows) {
      if (r.name == name && r.median_ms > 0) return r.work.*field / r.median_ms;
    }
    return 0.0;
  };
  MachinePeaks peaks{rate("peak_gemm_n1024", &BenchWork::matmul_flops),
                     rate("peak_depthwise_3x3", &BenchWork::depthwise_flops),
                     rate(fmt::format("peak_copy_{}mib", kCacheCopyMib), &BenchWork::copy_bytes),
                     rate("peak_copy_256mib", &BenchWork::copy_bytes)};
  peaks.conv_flops = std::max(peaks.gemm_flops, rate("peak_conv_3x3", &BenchWork::dense_flops));
  return peaks;
}

double time_at_peak(const BenchWork& work, const MachinePeaks& peaks) {
  if (!peaks.known()) return 0;
  const double compute = work.dense_flops / peaks.conv_flops + work.matmul_flops / peaks.gemm_flops +
                         work.depthwise_flops / peaks.depthwise_flops;
  const double bandwidth =
      work.bytes() <= kCacheResidentBytes ? std::max(peaks.cache_bytes, peaks.memory_bytes) : peaks.memory_bytes;
  return std::max(compute, work.bytes() / bandwidth);
}

}  // namespace dnd::experiments
