// Shared by the libFuzzer targets of this folder (built by .ci/fuzz, see README "Fuzzing and sanitizers").
// Each target feeds one input to one reader of untrusted files. A dnd::Error is the expected answer to a bad
// input; anything else (another exception, a crash, a sanitizer report) is a finding, and aborts.
// With DND_FUZZ_SEEDS=DIR set, a target's start-up writes its seed inputs (real files of the project's own
// writers) into DIR.
#pragma once

#include <ATen/Parallel.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include "src/core/check.h"

namespace dnd::fuzz {

// A folder of this process under the temp dir (/dev/shm where there is one), emptied.
inline std::string scratch_dir(const std::string& name) {
  const std::filesystem::path base = std::filesystem::exists("/dev/shm") ? "/dev/shm" : std::filesystem::temp_directory_path();
  const auto dir = base / ("dnd_fuzz_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

inline void write_file(const std::string& path, const void* data, size_t size) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
}

// Writes `prefix` and the bytes of `file` into $DND_FUZZ_SEEDS (if set) as `name`.
inline void offer_seed(const std::string& file, const std::string& name, const std::string& prefix = "") {
  const char* dir = std::getenv("DND_FUZZ_SEEDS");
  if (!dir) return;
  std::filesystem::create_directories(dir);
  std::ifstream in(file, std::ios::binary);
  const std::string bytes = prefix + std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  write_file((std::filesystem::path(dir) / name).string(), bytes.data(), bytes.size());
}

inline std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

[[noreturn]] inline void finding(const std::string& what) {
  std::fprintf(stderr, "FINDING: %s\n", what.c_str());
  std::abort();
}

// Runs `read`: a dnd::Error is fine, any other exception a finding.
template <class F>
int guarded(F&& read) {
  try {
    read();
  } catch (const dnd::Error&) {
  } catch (const std::exception& e) {
    finding(std::string("an exception that is not a dnd::Error: ") + e.what());
  }
  return 0;
}

}  // namespace dnd::fuzz
