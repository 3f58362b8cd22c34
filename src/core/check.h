// Checks that throw instead of asserting. Every failure names what was expected and what came.
#pragma once

#include <algorithm>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace dnd {

// Base of every error the project throws on purpose (bad input, bad config, corrupt file).
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A config value that is unknown, of the wrong type or inconsistent; `path()` is the YAML path, e.g.
// "model.unet.down_dims", `origin()` the file (or text) it came from where known.
class ConfigError : public Error {
 public:
  ConfigError(std::string path, std::string message, std::string origin = "")
      : Error((origin.empty() ? "" : origin + ": ") + (path.empty() ? "" : "config key '" + path + "': ") + message),
        path_(std::move(path)),
        message_(std::move(message)),
        origin_(std::move(origin)) {}
  const std::string& path() const { return path_; }
  const std::string& origin() const { return origin_; }
  // The same error naming `origin` in front, unless it names one already.
  ConfigError in(const std::string& origin) const {
    return origin_.empty() ? ConfigError(path_, message_, origin) : *this;
  }

 private:
  std::string path_, message_, origin_;
};

namespace detail {
inline void append_all(std::ostringstream&) {}
template <typename T, typename... Rest>
void append_all(std::ostringstream& out, const T& first, const Rest&... rest) {
  out << first;
  append_all(out, rest...);
}
}  // namespace detail

// Concatenates the arguments with operator<<.
template <typename... Args>
std::string str_cat(const Args&... args) {
  std::ostringstream out;
  detail::append_all(out, args...);
  return out.str();
}

// "a, b, c" for a message: the first 12 names, then " and N more".
inline std::string list_names(const std::vector<std::string>& names) {
  std::string out;
  const size_t shown = std::min<size_t>(names.size(), 12);
  for (size_t i = 0; i < shown; ++i) out += (i ? ", " : "") + names[i];
  if (names.size() > shown) out += str_cat(" and ", names.size() - shown, " more");
  return out;
}

}  // namespace dnd

// DND_CHECK(cond, parts...): throws dnd::Error("<parts...>") when cond is false.
#define DND_CHECK(cond, ...)                           \
  do {                                                 \
    if (!(cond)) {                                     \
      throw ::dnd::Error(::dnd::str_cat(__VA_ARGS__)); \
    }                                                  \
  } while (false)
