#include "src/core/rng.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/utils.h>

namespace dnd {

uint64_t derive_seed(uint64_t seed, const std::string& stream, uint64_t index) {
  uint64_t h = 1469598103934665603ull;  // FNV-1a
  for (unsigned char ch : stream) h = (h ^ ch) * 1099511628211ull;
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
