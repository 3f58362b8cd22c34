// Process start-up shared by every executable and the test binary: intra-op threads, the allocator's
// release policy, ATen's vectorised kernels, and a report of what is in effect (threads, allocator, BLAS,
// kernels).
#pragma once

#include <cstdint>
#include <string>

namespace dnd {

struct RuntimeOptions {
  int64_t threads = 0;  // intra-op threads; 0 = all cores
};

// Call first thing in main(). Sets LibTorch's intra-op thread count (its default is 1 here), tells the
// linked allocator to keep freed memory (tcmalloc release rate 0; without tcmalloc, glibc is tuned so
// that tensor buffers stay in the heap), and warns on stderr when the reference BLAS is loaded.
// On a CPU with AVX-512 (F, BW, VL, DQ) it selects ATen's AVX-512 kernels, which libtorch 1.13 leaves
// unused by default, unless the environment variable ATEN_CPU_CAPABILITY is already set (ATEN_CPU_CAPABILITY=avx2
// restores libtorch's default). Must run before the first tensor operation.
void init_runtime(const RuntimeOptions& options);

// One line: "threads=2 allocator=tcmalloc blas=openblas-openmp kernels=avx512".
std::string runtime_report();

// The allocator linked into this binary: "tcmalloc" or "glibc".
std::string allocator_name();

// The BLAS library the dynamic loader resolved (from /proc/self/maps), e.g. "openblas-openmp".
std::string loaded_blas();

// Peak resident memory of this process since start-up or the last reset_peak_resident() (VmHWM), MiB.
double peak_resident_mib();
// Returns the allocator's free pages to the system (tcmalloc's ReleaseFreeMemory, glibc's malloc_trim) and
// restarts the peak at the current resident size, so that peak_resident_mib() afterwards measures what the
// code in between needed rather than what the allocator kept from before.
void reset_peak_resident();

}  // namespace dnd
