// A small, portable random generator (a splitmix64 stream) for the data generators: the same numbers on every
// platform and standard library, which <random>'s distributions do not promise. Seed it with derive_seed
// (src/core/rng.h) per sequence.
#pragma once

#include <cmath>
#include <cstdint>

#include "src/core/constants.h"

namespace dnd {

class PortableRng {
 public:
  explicit PortableRng(uint64_t seed) : state_(seed) {}
  uint64_t next() {
    uint64_t z = (state_ += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
  }
  double uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }  // [0, 1)
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  double normal() {  // Box-Muller; one value per call keeps the stream simple
    const double u1 = 1.0 - uniform(), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
  }

 private:
  uint64_t state_;
};

}  // namespace dnd
