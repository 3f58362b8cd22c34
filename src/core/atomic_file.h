// Files written whole or not at all: the checkpoints, reports, tables and plot data.
#pragma once

#include <functional>
#include <iosfwd>
#include <string>

namespace dnd {

// Calls `write` on a stream to a temporary file beside `path`, flushes it to disk and renames it over `path`.
// If `write` throws (or the process dies), `path` keeps its previous content and the temporary is removed.
void write_file_atomically(const std::string& path, const std::function<void(std::ostream&)>& write);
void write_text_atomically(const std::string& path, const std::string& text);

// Throws dnd::Error naming `option` (e.g. "--json") and `path` unless a file can be written there: the folder
// exists (or can be made) and is writable, and `path` is not a folder. For outputs of long runs, checked first.
void check_writable(const std::string& path, const std::string& option);

}  // namespace dnd
