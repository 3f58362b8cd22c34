// The config's typed choices: the task, each task's trained methods and a few switches, each value with the
// one name its YAML key takes. The config reader turns names into values and the writer back; everywhere
// else the values are compared, so a misspelt method does not compile. What a method is (its parts, filter,
// losses, label) is declared in its task's method list (src/filters/disk_methods.h, kitti_methods.h).
#pragma once

#include <cstddef>
#include <optional>
#include <ostream>
#include <string>
#include <string_view>
#include <type_traits>

namespace dnd {

enum class Task { kToy, kDisk, kKitti };
// disk.method: the rows of the paper's disk table that train (docs/design.md §7).
enum class DiskMethod { kDnd, kVint, kBackpropKf, kPiecewiseKf, kLstm, kTransformer };
// kitti.method: DnD and the baselines of the paper's KITTI table (docs/design.md §16).
enum class KittiMethod { kDnd, kDekf, kDukf, kDmcukf, kDpf, kLstmDy, kLstmUni, kSmoother };
// kitti.baseline.smoother_loss: the E2E smoother's surrogate loss on the velocities or the positions.
enum class SmootherLoss { kVel, kPos };
// kitti.baseline.loss: the filter baselines' training loss.
enum class FilterLoss { kMixed, kError, kLike };
// kitti.data.layout: the raw KITTI odometry layout or the 50x150 one of the differentiable-filter papers.
enum class KittiLayout { kRaw, kDpf };

template <class E>
struct NamedValue {
  E value;
  const char* name;
};

// The names of each enum, in declaration order (the docs list them in this order).
template <class E>
struct ChoiceNames;
template <>
struct ChoiceNames<Task> {
  static constexpr NamedValue<Task> list[] = {
      {Task::kToy, "toy"}, {Task::kDisk, "disk"}, {Task::kKitti, "kitti"}};
};
template <>
struct ChoiceNames<DiskMethod> {
  static constexpr NamedValue<DiskMethod> list[] = {{DiskMethod::kDnd, "dnd"},
                                                    {DiskMethod::kVint, "vint"},
                                                    {DiskMethod::kBackpropKf, "backprop_kf"},
                                                    {DiskMethod::kPiecewiseKf, "piecewise_kf"},
                                                    {DiskMethod::kLstm, "lstm"},
                                                    {DiskMethod::kTransformer, "transformer"}};
};
template <>
struct ChoiceNames<KittiMethod> {
  static constexpr NamedValue<KittiMethod> list[] = {
      {KittiMethod::kDnd, "dnd"},          {KittiMethod::kDekf, "dekf"},
      {KittiMethod::kDukf, "dukf"},        {KittiMethod::kDmcukf, "dmcukf"},
      {KittiMethod::kDpf, "dpf"},          {KittiMethod::kLstmDy, "lstm_dy"},
      {KittiMethod::kLstmUni, "lstm_uni"}, {KittiMethod::kSmoother, "smoother"}};
};
template <>
struct ChoiceNames<SmootherLoss> {
  static constexpr NamedValue<SmootherLoss> list[] = {{SmootherLoss::kVel, "vel"},
                                                      {SmootherLoss::kPos, "pos"}};
};
template <>
struct ChoiceNames<FilterLoss> {
  static constexpr NamedValue<FilterLoss> list[] = {
      {FilterLoss::kMixed, "mixed"}, {FilterLoss::kError, "error"}, {FilterLoss::kLike, "like"}};
};
template <>
struct ChoiceNames<KittiLayout> {
  static constexpr NamedValue<KittiLayout> list[] = {{KittiLayout::kRaw, "raw"}, {KittiLayout::kDpf, "dpf"}};
};

template <class E, class = void>
struct IsChoice : std::false_type {};
template <class E>
struct IsChoice<E, std::void_t<decltype(ChoiceNames<E>::list)>> : std::true_type {};

// The YAML name of a value.
template <class E, std::enable_if_t<IsChoice<E>::value, int> = 0>
const char* name_of(E value) {
  for (const auto& n : ChoiceNames<E>::list)
    if (n.value == value) return n.name;
  return "?";
}

// The value of a YAML name; none for a name that is not one.
template <class E>
std::optional<E> choice_from_name(std::string_view name) {
  for (const auto& n : ChoiceNames<E>::list)
    if (name == n.name) return n.value;
  return std::nullopt;
}

// "a, b, c": the names of E, for messages.
template <class E>
std::string choice_names(const char* separator = ", ") {
  std::string out;
  for (const auto& n : ChoiceNames<E>::list) out += (out.empty() ? "" : separator) + std::string(n.name);
  return out;
}

// Messages (str_cat, DND_CHECK) print a choice by its name.
template <class E, std::enable_if_t<IsChoice<E>::value, int> = 0>
std::ostream& operator<<(std::ostream& os, E value) {
  return os << name_of(value);
}

}  // namespace dnd
