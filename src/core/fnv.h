// FNV-1a 64, the one hash of the project: checksums of checkpoints and caches, cache keys, seed streams.
#pragma once

#include <cstddef>
#include <cstdint>

namespace dnd {

constexpr uint64_t kFnvOffsetBasis = 14695981039346656037ull;
constexpr uint64_t kFnvPrime = 1099511628211ull;

// The hash of `size` bytes at `data`, continuing from `hash` (the offset basis starts a new one).
inline uint64_t fnv1a64(const void* data, size_t size, uint64_t hash = kFnvOffsetBasis) {
  const auto* bytes = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < size; ++i) hash = (hash ^ bytes[i]) * kFnvPrime;
  return hash;
}

}  // namespace dnd
