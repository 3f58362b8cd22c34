// What the method lists of both tasks (disk_methods.cpp, kitti_methods.cpp) share: finding an entry, the loss
// of a training stage with an error that names the stages a method trains in, and a filter name list.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "src/core/check.h"
#include "src/core/config/choices.h"

namespace dnd::filters {

// The entry of `method` in `list` (entries with a `method` member); `key` is its config key in the error.
template <class Spec, class Method>
const Spec& find_method(const std::vector<Spec>& list, Method method, const char* key) {
  for (const auto& m : list)
    if (m.method == method) return m;
  throw Error(str_cat(key, " ", method, " has no entry in its task's method list"));
}

// The entry named `name` in `list` (entries with a `name` member), or null.
template <class Spec>
const Spec* find_named(const std::vector<Spec>& list, const std::string& name) {
  for (const auto& s : list)
    if (name == s.name) return &s;
  return nullptr;
}

// losses[s - first_stage] for `stage`; throws ConfigError (train.stage) naming the stages whose loss is not
// `none`, for the method `method` of config key `key`.
template <class Loss, size_t N, class Method>
Loss stage_loss(const std::array<Loss, N>& losses, int64_t first_stage, int64_t stage, Loss none,
                const char* key, Method method) {
  const int64_t i = stage - first_stage;
  if (i >= 0 && i < static_cast<int64_t>(N) && losses[static_cast<size_t>(i)] != none)
    return losses[static_cast<size_t>(i)];
  std::string stages;
  for (size_t s = 0; s < N; ++s)
    if (losses[s] != none)
      stages += (stages.empty() ? "" : ", ") + std::to_string(first_stage + static_cast<int64_t>(s));
  throw ConfigError("train.stage", str_cat(key, " ", method, " trains in stage ", stages, ", got ", stage));
}

// The names of the methods of `methods`, then those of `references`.
template <class Spec, class Reference>
std::vector<std::string> filter_names(const std::vector<Spec>& methods,
                                      const std::vector<Reference>& references) {
  std::vector<std::string> names;
  for (const auto& m : methods) names.push_back(name_of(m.method));
  for (const auto& r : references) names.push_back(r.name);
  return names;
}

}  // namespace dnd::filters
