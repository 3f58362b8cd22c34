#include "eval/evaluate.h"

#include <fmt/format.h>

namespace dnd::eval {

std::string format_table(const std::vector<train::MetricRow>& rows) {
  if (rows.empty()) return "(no rows)\n";
  std::string out;
  for (const auto& kv : rows.front()) out += fmt::format("{:>14}", kv.first);
  out += "\n";
  for (const auto& row : rows) {
    for (const auto& kv : row) out += fmt::format("{:>14.4f}", kv.second);
    out += "\n";
  }
  return out;
}

}  // namespace dnd::eval
