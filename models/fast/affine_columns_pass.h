// The loop shared by affine_columns and affine_columns_float16 (models/fast/cpu_kernels.h): y = bias +
// columns^T x for a row-major (in, out) matrix of `Element`s, its rows four at a time, then one at a time.
//   add_four(r0, r1, r2, r3, x0, x1, x2, x3): y += x0 r0 + x1 r1 + x2 r2 + x3 r3 over the out outputs
//   add_one(r, x0): y += x0 r
// Included only by the two kernels' files.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>

namespace dnd::models {

template <class Element, class AddFour, class AddOne>
void affine_columns_pass(const float* x, const Element* columns, const float* bias, float* y, int64_t in,
                         int64_t out, AddFour add_four, AddOne add_one) {
  if (bias) {
    std::memcpy(y, bias, static_cast<size_t>(out) * sizeof(float));
  } else {
    std::fill(y, y + out, 0.0f);
  }
  int64_t j = 0;
  for (; j + 4 <= in; j += 4) {
    const Element* r = columns + j * out;
    add_four(r, r + out, r + 2 * out, r + 3 * out, x[j], x[j + 1], x[j + 2], x[j + 3]);
  }
  for (; j < in; ++j) add_one(columns + j * out, x[j]);
}

}  // namespace dnd::models
