// The YAML config reader: any text is a config or a dnd::Error; an accepted config written back reads as itself.
#include <cstddef>
#include <cstdint>

#include "fuzz/fuzz_support.h"
#include "src/core/config.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  return dnd::fuzz::guarded([&] {
    const std::string yaml = dnd::to_yaml(dnd::parse_config(text, "fuzz input"));
    if (dnd::to_yaml(dnd::parse_config(yaml, "written back")) != yaml) dnd::fuzz::finding("to_yaml does not read back");
  });
}
