// GCC's vector types of 4, 8 and 16 floats for the hand-vectorised loops of models/fast: written once as
// templates over `Lanes` and inlined into one function per instruction set (src/core/cpu_clones.h), where the
// compiler maps them onto SSE, AVX2 or AVX-512 registers. Included only by the kernels' files.
// The vectors are passed only between always-inline functions compiled into each instruction set's function:
// GCC's note that their ABI depends on the instruction set does not apply (GCC reports it at the end of the
// file, so it is off for the whole file).
#pragma once

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"
#endif

namespace dnd::models {

typedef float Float4 __attribute__((vector_size(16)));
typedef float Float8 __attribute__((vector_size(32)));
typedef float Float16 __attribute__((vector_size(64)));

template <int Lanes>
struct FloatVectorOf;
template <>
struct FloatVectorOf<4> {
  using type = Float4;
};
template <>
struct FloatVectorOf<8> {
  using type = Float8;
};
template <>
struct FloatVectorOf<16> {
  using type = Float16;
};
template <int Lanes>
using FloatVector = typename FloatVectorOf<Lanes>::type;

}  // namespace dnd::models
