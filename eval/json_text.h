// Small helpers for the JSON reports the evaluations write by hand.
#pragma once

#include <string>

namespace dnd::eval {

// `s` as a JSON string literal, quotes included (escapes '"' and '\').
inline std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (const char c : s) out += (c == '"' || c == '\\') ? std::string("\\") + c : std::string(1, c);
  return out + "\"";
}

}  // namespace dnd::eval
