// The part of an optimiser step's global batch that this process computes in data-parallel training
// (src/core/distributed.h); in one process, all of it. Every rank makes the step's random draws at the global
// size from the same generator state and keeps its own rows, so N ranks of batch b draw exactly what one
// process of batch N·b draws. A draw that cannot be made at the global size (the sampling noise inside a
// rollout) comes from `own`: a generator of this rank alone, or the shared generator in one process.
#pragma once

#include <ATen/core/Generator.h>
#include <ATen/core/Tensor.h>

#include <cstdint>

#include "src/core/check.h"

namespace dnd {

struct BatchShard {
  int64_t index = 0;             // this rank, 0 .. count-1
  int64_t count = 1;             // ranks
  at::Generator* own = nullptr;  // null: the shared generator

  // The global size of a draw whose local size is `local`.
  int64_t global(int64_t local) const { return local * count; }
  // This rank's rows [index·n, (index+1)·n) of a draw made at the global size, n = rows / count.
  at::Tensor mine(const at::Tensor& global_draw) const {
    if (count == 1) return global_draw;
    DND_CHECK(global_draw.dim() > 0 && global_draw.size(0) % count == 0, "BatchShard: a draw of ",
              global_draw.sizes(), " does not split into ", count, " equal shards along its first dimension");
    const int64_t n = global_draw.size(0) / count;
    return global_draw.narrow(0, index * n, n);
  }
  at::Generator& own_or(at::Generator& shared) const { return own != nullptr ? *own : shared; }
};

}  // namespace dnd
