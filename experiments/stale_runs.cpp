#include "experiments/stale_runs.h"

#include <fmt/format.h>

#include <sstream>

#include "src/core/check.h"
#include "src/core/checkpoint.h"

namespace dnd::experiments {

std::string differing_lines(const std::string& trained, const std::string& wanted, int max_lines) {
  std::istringstream a(trained), b(wanted);
  std::string out, x, y;
  for (int shown = 0; shown < max_lines;) {
    const bool more_a = static_cast<bool>(std::getline(a, x)), more_b = static_cast<bool>(std::getline(b, y));
    if (!more_a && !more_b) break;
    if (!more_a) x = "(nothing)";
    if (!more_b) y = "(nothing)";
    if (x == y) continue;
    out += fmt::format("\n  trained: {}\n  wanted:  {}", x, y);
    ++shown;
  }
  return out;
}

int64_t require_trained_with(const Config& wanted, const std::string& path, const std::string& what,
                             const std::string& fix) {
  const auto checkpoint = load_checkpoint(path);
  const auto stored = to_yaml(parse_config(checkpoint.config_yaml, path + " [config]"));
  const auto asked = to_yaml(wanted);
  if (stored == asked) return checkpoint.step;
  throw Error(fmt::format("{}: {} was trained with other settings than asked now; {}{}", what, path, fix,
                          differing_lines(stored, asked)));
}

}  // namespace dnd::experiments
