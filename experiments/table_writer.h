// The files of a table (`dnd table`, both tasks): table.md, table.json and table.csv written from one list
// of columns, so that each column is named and formatted once.
//   table.md    the columns that have a Markdown header, one row per line, then `note`
//   table.json  {<meta>..., "rows": [{<key>: <value>, ...}, ...]}, every column
//   table.csv   a header of keys, then one line per row, every column whose values are scalars
#pragma once

#include <nlohmann/json.hpp>

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace dnd::experiments {

struct TableCell {
  nlohmann::json value;  // JSON and CSV (null: an empty CSV cell)
  std::string text;      // Markdown
};

struct TableColumn {
  std::string header;  // Markdown; empty: JSON (and CSV) only
  std::string key;     // JSON and CSV
  std::function<TableCell(size_t row)> cell;
  bool csv = true;  // false: a value that is no scalar (JSON only)
};

// A number with its Markdown text in `format` (fmt syntax); NaN (or `blank`) gives null and "".
TableCell number_cell(double value, const char* format, bool blank = false);
// A duration in seconds shown as "1h06m"; negative (unknown) gives null and "".
TableCell duration_cell(double seconds);
// A count shown as it is; `blank` gives null and "".
TableCell count_cell(int64_t value, bool blank);
// A string shown as it is.
TableCell text_cell(const std::string& value);

std::string table_markdown(const std::vector<TableColumn>& columns, size_t rows, const std::string& note);

// Writes the three files into `dir` (created), each to a temporary file renamed over the target.
void write_table_files(const std::string& dir, const std::vector<TableColumn>& columns, size_t rows,
                       const nlohmann::json& meta, const std::string& note);

}  // namespace dnd::experiments
