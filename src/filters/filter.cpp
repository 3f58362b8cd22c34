#include "src/filters/filter.h"

#include <torch/torch.h>

#include <vector>

#include "src/core/check.h"

namespace dnd::filters {

torch::Tensor Filter::run(const torch::Tensor& observations, const torch::Tensor& initial_state) {
  DND_CHECK(observations.dim() >= 2, name(), " run: observations must be (T, B, ...), got ", observations.sizes());
  reset(initial_state);
  std::vector<torch::Tensor> means;
  means.reserve(static_cast<size_t>(observations.size(0)));
  for (int64_t t = 0; t < observations.size(0); ++t) means.push_back(step(observations[t]).mean);
  return torch::stack(means, 0);
}

}  // namespace dnd::filters
