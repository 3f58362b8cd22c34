#include "src/core/atomic_file.h"

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include "src/core/check.h"

namespace dnd {

namespace fs = std::filesystem;

void write_file_atomically(const std::string& path, const std::function<void(std::ostream&)>& write) {
  const fs::path target(path);
  if (target.has_parent_path()) fs::create_directories(target.parent_path());
  const fs::path tmp = target.string() + ".tmp." + std::to_string(::getpid());
  try {
    {
      std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
      DND_CHECK(out, "cannot write '", tmp.string(),
                "': check that the folder is writable and the disk not full");
      write(out);
      out.flush();
      DND_CHECK(out, "writing '", tmp.string(), "' failed: is the disk full?");
    }
    // Make the bytes durable before the rename makes them visible.
    if (FILE* f = std::fopen(tmp.c_str(), "rb")) {
      ::fsync(fileno(f));
      std::fclose(f);
    }
    fs::rename(tmp, target);
  } catch (...) {
    std::error_code ignored;
    fs::remove(tmp, ignored);
    throw;
  }
}

void write_text_atomically(const std::string& path, const std::string& text) {
  write_file_atomically(path, [&](std::ostream& out) { out << text; });
}

void check_writable(const std::string& path, const std::string& option) {
  const fs::path target(path);
  std::error_code error;
  DND_CHECK(!fs::is_directory(target, error), option, " '", path, "' is a folder; give a file name");
  const fs::path folder = target.has_parent_path() ? target.parent_path() : fs::path(".");
  fs::create_directories(folder, error);
  DND_CHECK(fs::is_directory(folder, error) && ::access(folder.c_str(), W_OK) == 0, option, " '", path,
            "': the folder '", folder.string(), "' cannot be written (missing, not a folder or read-only)");
}

}  // namespace dnd
