// A name made of [a-z0-9_] from a label: "DnD (10s with gt)" -> "dnd_10s_with_gt" (folder and column names).
#pragma once

#include <cctype>
#include <string>

namespace dnd {

inline std::string slug(const std::string& label) {
  std::string out;
  for (const char c : label) {
    if (std::isalnum(static_cast<unsigned char>(c))) {
      out += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    } else if (!out.empty() && out.back() != '_') {
      out += '_';
    }
  }
  while (!out.empty() && out.back() == '_') out.pop_back();
  return out;
}

}  // namespace dnd
