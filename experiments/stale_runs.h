// Results derived from a config are reused only for that config: a run folder or a fold's result whose
// settings differ from what is asked now is refused with the difference, never reused silently.
#pragma once

#include <string>

#include "src/core/config.h"

namespace dnd::experiments {

// The first `max_lines` lines where two texts differ, each as "\n  trained: A\n  wanted:  B" ("" if none).
std::string differing_lines(const std::string& trained, const std::string& wanted, int max_lines = 4);

// Throws, naming `what`, the checkpoint, the differing lines and `fix`, when the checkpoint at `path` was
// trained with other settings than `wanted`; both are compared as this build resolves them, so that fields
// added since keep their defaults on both sides. Returns the checkpoint's step.
int64_t require_trained_with(const Config& wanted, const std::string& path, const std::string& what,
                          const std::string& fix);

}  // namespace dnd::experiments
