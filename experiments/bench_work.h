// The work a benchmark row does and the machine's limits for it, behind the "% of peak" lines of dnd bench.
//
//   count_work(fn)      runs fn once on this thread and counts the arithmetic of the ATen convolutions and matrix
//                       products it dispatches (forward and backward), split into dense convolutions, depthwise
//                       ones (groups > 1) and matrix products, with the bytes of their operands and results
//   machine_peak_rows   micro-benchmarks of this machine at the bench's thread count:
//                         peak_gemm_n1024       one 1024 x 1024 x 1024 float GEMM (torch::mm, OpenBLAS)
//                         peak_conv_3x3         one dense 3x3 convolution of 64 to 64 channels over a (1, 64,
//                                               64, 64) channels-last map (oneDNN, which runs the models'
//                                               dense convolutions and can beat OpenBLAS's GEMM rate)
//                         peak_depthwise_3x3    one depthwise 3x3 convolution over a (1, 96, 64, 64)
//                                               channels-last map, EfficientNet-B0's widest at 128 px
//                                               (the models' own pass, models/fast/cpu_kernels.h)
//                         peak_copy_16mib       copying 8 MiB into 8 MiB, read and written: the bandwidth of
//                                               a working set that stays in the caches between calls
//                         peak_copy_256mib      the same for 256 MiB: the memory's bandwidth
//   time_at_peak(work, rows)  the time the peaks allow for `work`: the larger of its arithmetic at the peaks
//                       (matrix products at the GEMM's rate, dense convolutions at the faster of the GEMM's and
//                       the 3x3 convolution's, depthwise at the depthwise one) and its bytes at the copies'
//                       bandwidth (the cache's for at most kCacheResidentBytes, e.g. the U-Net's 10 MB of weights
//                       read once per call, else the memory's)
//
// Counted is what dominates the models' arithmetic; element-wise ops (GroupNorm, activations, the sampler's
// arithmetic) are not, so a row's time at peak is a lower bound and its "% of peak" an upper bound. The
// hand-written inference kernels (src/models/fast) dispatch no ATen op: their rows count the work of the
// equivalent module path.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "experiments/benchmark.h"

namespace dnd::experiments {

constexpr int64_t kCacheCopyMib = 16;
constexpr double kCacheResidentBytes = 32.0 * (1 << 20);

// Runs `fn` once and returns the work of the ATen ops it dispatched on this thread.
BenchWork count_work(const std::function<void()>& fn);

// The rows named above, each with its work (flops or bytes) set.
std::vector<BenchResult> machine_peak_rows(double min_seconds);

// Whether `r` is one of machine_peak_rows'.
bool is_peak_row(const BenchResult& r);

// The rates of machine_peak_rows' rows found among `rows`, per ms; known() when the GEMM, depthwise and two
// copy rows are there (without the 3x3 convolution row, the GEMM's rate stands in for it).
struct MachinePeaks {
  double gemm_flops = 0, depthwise_flops = 0, cache_bytes = 0, memory_bytes = 0;
  double conv_flops = 0;  // dense convolutions: the faster of the GEMM and the 3x3 convolution
  bool known() const { return gemm_flops > 0 && depthwise_flops > 0 && cache_bytes > 0 && memory_bytes > 0; }
};
MachinePeaks machine_peaks(const std::vector<BenchResult>& rows);

// The time (ms) `peaks` allow for `work`; 0 when they are not known.
double time_at_peak(const BenchWork& work, const MachinePeaks& peaks);

}  // namespace dnd::experiments
