#include "src/core/rng.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/utils.h>

#include "src/core/fnv.h"

namespace dnd {

uint64_t derive_seed(uint64_t seed, const std::string& stream, uint64_t index) {
  // FNV-1a from this start value (not the standard offset basis): it fixes every derived seed, so it stays.
  const uint64_t h = fnv1a64(stream.data(), stream.size(), 1469598103934665603ull);
  uint64_t z =
      seed ^ (h + 0x9e3779b97f4a7c15ull + (index << 6) + (index >> 2)) ^ (index * 0xd1b54a32d192ed03ull);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;  // splitmix64 finaliser
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

void seed_torch(uint64_t seed) {
  torch::manual_seed(seed);
}  // also seeds every CUDA device's generator

at::Generator make_cpu_generator(uint64_t seed) {
  return at::detail::createCPUGenerator(seed);
}

}  // namespace dnd
