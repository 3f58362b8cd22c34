// Seeding. One seed in the config drives everything; independent streams are derived from it by name and
// index, so that e.g. sequence 17 of the test split is the same whatever else was generated before it.
#pragma once

#include <ATen/core/Generator.h>

#include <cstdint>
#include <string>

namespace dnd {

// A well-mixed 64-bit seed for the stream (seed, stream, index) (splitmix64 over an FNV-1a hash of the name).
uint64_t derive_seed(uint64_t seed, const std::string& stream, uint64_t index = 0);

// Seeds LibTorch's default CPU generator (module initialisation, dropout) and, where present, CUDA's.
void seed_torch(uint64_t seed);

// A CPU generator of its own, for noise that must be repeatable independently of everything else
// (e.g. the sampling noise of the diffusion update). Draw on the CPU and move to the device: the same
// seed then gives the same numbers on every device.
at::Generator make_cpu_generator(uint64_t seed);

}  // namespace dnd
