#include "experiments/table_writer.h"

#include <fmt/format.h>

#include <cmath>
#include <filesystem>
#include <ostream>

#include "src/core/atomic_file.h"
#include "src/core/progress.h"

namespace dnd::experiments {
namespace {

std::string csv_field(const nlohmann::json& value) {
  if (value.is_null()) return "";
  if (value.is_string()) {
    std::string quoted = "\"";
    for (const char c : value.get<std::string>())
      quoted += c == '"' ? std::string("\"\"") : std::string(1, c);
    return quoted + "\"";
  }
  if (value.is_boolean()) return value.get<bool>() ? "1" : "0";
  return value.dump();
}

}  // namespace

TableCell number_cell(double value, const char* format, bool blank) {
  if (blank || std::isnan(value)) return {nullptr, ""};
  return {value, fmt::format(fmt::runtime(format), value)};
}

TableCell duration_cell(double seconds) {
  return seconds >= 0 ? TableCell{seconds, format_duration(seconds)} : TableCell{nullptr, ""};
}

TableCell count_cell(int64_t value, bool blank) {
  return blank ? TableCell{nullptr, ""} : TableCell{value, std::to_string(value)};
}

TableCell text_cell(const std::string& value) {
  return {value, value};
}

std::string table_markdown(const std::vector<TableColumn>& columns, size_t rows, const std::string& note) {
  std::string header = "|", rule = "|";
  for (const auto& c : columns) {
    if (c.header.empty()) continue;
    header += " " + c.header + " |";
    rule += " --- |";
  }
  std::string out = header + "\n" + rule + "\n";
  for (size_t r = 0; r < rows; ++r) {
    out += "|";
    for (const auto& c : columns)
      if (!c.header.empty()) out += " " + c.cell(r).text + " |";
    out += "\n";
  }
  return note.empty() ? out : out + "\n" + note + "\n";
}

void write_table_files(const std::string& dir, const std::vector<TableColumn>& columns, size_t rows,
                       const nlohmann::json& meta, const std::string& note) {
  namespace fs = std::filesystem;
  fs::create_directories(dir);
  write_file_atomically((fs::path(dir) / "table.md").string(),
                        [&](std::ostream& os) { os << table_markdown(columns, rows, note); });
  nlohmann::json json = meta;
  json["rows"] = nlohmann::json::array();
  for (size_t r = 0; r < rows; ++r) {
    nlohmann::json row = nlohmann::json::object();
    for (const auto& c : columns) row[c.key] = c.cell(r).value;
    json["rows"].push_back(row);
  }
  write_file_atomically((fs::path(dir) / "table.json").string(),
                        [&](std::ostream& os) { os << json.dump(2) << "\n"; });
  write_file_atomically((fs::path(dir) / "table.csv").string(), [&](std::ostream& os) {
    std::string line;
    for (const auto& c : columns)
      if (c.csv) line += (line.empty() ? "" : ",") + c.key;
    os << line << "\n";
    for (size_t r = 0; r < rows; ++r) {
      line.clear();
      bool first = true;
      for (const auto& c : columns) {
        if (!c.csv) continue;
        line += (first ? "" : ",") + csv_field(c.cell(r).value);
        first = false;
      }
      os << line << "\n";
    }
  });
}

}  // namespace dnd::experiments
