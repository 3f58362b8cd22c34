// Helpers shared by the tests: a scratch folder per test, the golden folder, tensor comparison.
// Include this first in every test file: LibTorch pulls in glog, whose CHECK macro would otherwise replace
// Catch's (a failing glog CHECK aborts the process instead of reporting), so glog's is removed here.
#pragma once

#include <torch/types.h>
#include <unistd.h>
#undef CHECK
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <initializer_list>
#include <iostream>
#include <string>

#include "src/core/check.h"

namespace dnd::testing {

// A fresh, empty folder under the system temp dir, removed when the object goes away.
class ScratchDir {
 public:
  explicit ScratchDir(const std::string& name) {
    path_ = std::filesystem::temp_directory_path() / ("dnd_test_" + name + "_" + std::to_string(::getpid()));
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~ScratchDir() {
    std::error_code ignored;
    std::filesystem::remove_all(path_, ignored);
  }
  std::string file(const std::string& name) const { return (path_ / name).string(); }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

// $DND_GOLDEN_DIR, else the folder CMake was configured with (DND_GOLDEN_DIR, by default golden/ beside the checkout).
inline std::string golden_dir() {
  if (const char* env = std::getenv("DND_GOLDEN_DIR")) return env;
  return DND_GOLDEN_DIR_DEFAULT;
}

// The path of a golden file, or "" after printing the tag that makes CTest report the test as skipped.
inline std::string golden_file_or_skip(const std::string& name) {
  const auto path = std::filesystem::path(golden_dir()) / name;
  if (std::filesystem::exists(path)) return path.string();
  std::cout << "[dnd-skipped] golden file " << path << " absent (set DND_GOLDEN_DIR)" << std::endl;
  return "";
}

// Whether the golden map holds every one of `names`; prints a [dnd-skipped] line naming the first absent
// entry otherwise, so that a section runs on any golden file of the same layout that has its entries.
template <class Map>
bool golden_has(const Map& golden, std::initializer_list<const char*> names, const std::string& what) {
  for (const char* name : names) {
    if (golden.count(name) == 0) {
      std::cout << "[dnd-skipped] " << what << ": the golden file has no '" << name << "'" << std::endl;
      return false;
    }
  }
  return true;
}

// The entries of `golden` under `prefix` (e.g. "param_pert/"), or none with a [dnd-skipped] line.
template <class Map>
bool golden_has_prefix(const Map& golden, const std::string& prefix, const std::string& what) {
  for (const auto& entry : golden) {
    if (entry.first.compare(0, prefix.size(), prefix) == 0) return true;
  }
  std::cout << "[dnd-skipped] " << what << ": the golden file has no '" << prefix << "*' entries" << std::endl;
  return false;
}

inline std::string source_path(const std::string& relative) {
  return std::string(DND_SOURCE_DIR) + "/" + relative;
}

inline double max_abs_diff(const torch::Tensor& a, const torch::Tensor& b) {
  DND_CHECK(a.sizes() == b.sizes(), "max_abs_diff: shapes ", a.sizes(), " and ", b.sizes(), " differ");
  return (a.to(torch::kFloat64) - b.to(torch::kFloat64)).abs().max().item<double>();
}

}  // namespace dnd::testing
