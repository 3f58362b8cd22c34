// Data-parallel training on LibTorch's own distributed layer (c10d): every process of a job is one rank of a
// group of WORLD_SIZE ranks that meet through c10d's TCPStore at MASTER_ADDR:MASTER_PORT, as `torchrun` and
// Slurm's `srun` start them (or `dnd train --nproc N` on one machine); gradients go through the process
// group's allreduce (ProcessGroupGloo on CPU tensors, ProcessGroupNCCL on CUDA tensors where the LibTorch
// build has it). Without WORLD_SIZE (or with 1) nothing here is used and a run is one process.
//
// A build without c10d's Gloo (libgloo-dev missing when CMake ran) refuses WORLD_SIZE > 1 naming the package.
#pragma once

#include <ATen/core/Tensor.h>

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace dnd {

// The job's layout, from the environment variables RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT.
struct DistributedEnvironment {
  int64_t rank = 0;
  int64_t world_size = 1;
  int64_t local_rank = 0;
  std::string master_addr = "127.0.0.1";
  int64_t master_port = 29500;
  bool data_parallel() const { return world_size > 1; }
};

// Reads the variables above; unset ones keep the defaults (rank 0 of 1). A malformed value (not an integer,
// RANK outside [0, WORLD_SIZE), a port outside 1..65535) is an error naming the variable.
DistributedEnvironment distributed_environment();

// Whether this build can join a data-parallel group (c10d with Gloo compiled in).
bool data_parallel_available();

// `dnd train --nproc N`: starts N ranks of `args` (args[0]: the executable) on this machine with RANK,
// LOCAL_RANK, WORLD_SIZE, MASTER_ADDR=127.0.0.1 and a free MASTER_PORT, their output on this process's, and
// waits for them; when one rank fails the others are ended (SIGTERM). True when every rank exits with 0.
bool run_local_ranks(const std::vector<std::string>& args, int64_t nproc);

// A TCP port of the loopback that is free now (the kernel's choice for port 0), for MASTER_PORT.
int free_local_port();

// One rank's membership of the group. Collective calls must be made by every rank in the same order; each
// fails with an error naming the rank (instead of hanging) when another rank has died, or after `timeout`.
class DataParallelGroup {
 public:
  DataParallelGroup(const DistributedEnvironment& environment, std::chrono::milliseconds timeout);
  ~DataParallelGroup();
  DataParallelGroup(const DataParallelGroup&) = delete;
  DataParallelGroup& operator=(const DataParallelGroup&) = delete;

  int64_t rank() const { return rank_; }
  int64_t world_size() const { return world_size_; }

  // Averages the gradients of `parameters` (those that require one) over the ranks while backward runs: a
  // hook on each parameter's gradient notes it, and a bucket's allreduce starts as soon as backward has
  // computed every gradient in it. Buckets are flat, of one dtype and device, of at most `bucket_bytes`,
  // over the parameters in reverse order (the order backward reaches them), and start in bucket order on
  // every rank (a bucket waits for those before it). Call once, before the first backward.
  void attach(const std::vector<at::Tensor>& parameters, int64_t bucket_bytes = int64_t{25} << 20);
  // After each backward pass (one per optimiser step, after zero_grad): starts the buckets not started yet,
  // waits for all and sets each attached parameter's gradient to its mean over the ranks. A parameter that
  // backward reached on some ranks only counts as zero on the others; one it reached on no rank keeps the
  // gradient it had (as in one process).
  void average_gradients();
  // Copies rank 0's values of `tensors` (same shapes on every rank) into every rank's, in place.
  void broadcast_from_first(const std::vector<at::Tensor>& tensors);
  // The mean of `value` over the ranks.
  double mean(double value);
  void barrier();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int64_t rank_ = 0, world_size_ = 1;
};

}  // namespace dnd
