#include "src/core/progress.h"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "src/core/check.h"
#include "src/core/checkpoint.h"

namespace dnd {

std::string format_duration(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "?";
  const auto s = static_cast<int64_t>(std::llround(seconds));
  if (s >= 3600) return fmt::format("{}h{:02d}m", s / 3600, (s % 3600) / 60);
  if (s >= 60) return fmt::format("{}m{:02d}s", s / 60, s % 60);
  return fmt::format("{}s", s);
}

Progress::Progress(std::string label, int64_t total, int64_t start, double plain_interval_s, std::FILE* out)
    : label_(std::move(label)),
      total_(total),
      start_(start),
      plain_interval_s_(plain_interval_s),
      out_(out),
      tty_(::isatty(fileno(out)) != 0),
      t0_(std::chrono::steady_clock::now()),
      last_print_(t0_) {}

void Progress::update(int64_t done, const std::string& extra) {
  const auto now = std::chrono::steady_clock::now();
  const double since = std::chrono::duration<double>(now - last_print_).count();
  if (since < (tty_ ? 0.2 : plain_interval_s_)) return;
  last_print_ = now;
  print(done, extra, false);
}

void Progress::finish(const std::string& extra) {
  if (finished_) return;
  finished_ = true;
  print(total_, extra, true);
}

void Progress::print(int64_t done, const std::string& extra, bool final) {
  const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  const double rate = elapsed > 0 ? static_cast<double>(done - start_) / elapsed : 0.0;
  const double eta = rate > 0 ? static_cast<double>(total_ - done) / rate : NAN;
  std::string line = fmt::format("{}  {}/{}  {:.1f}/s  ", label_, done, total_, rate);
  line += final ? "took " + format_duration(elapsed) : "ETA " + format_duration(eta);
  if (!extra.empty()) line += "  " + extra;
  if (tty_) {
    std::fprintf(out_, "\r\033[K%s%s", line.c_str(), final ? "\n" : "");
  } else {
    std::fprintf(out_, "%s\n", line.c_str());
  }
  std::fflush(out_);
}

MetricsWriter::MetricsWriter(const std::string& stem)
    : csv_path_(stem + ".csv"), jsonl_path_(stem + ".jsonl") {
  const auto parent = std::filesystem::path(csv_path_).parent_path();
  if (!parent.empty()) std::filesystem::create_directories(parent);
  std::ifstream existing(csv_path_);
  std::string header;
  if (existing && std::getline(existing, header) && !header.empty()) {
    std::stringstream ss(header);
    for (std::string c; std::getline(ss, c, ',');) columns_.push_back(c);
  }
}

void MetricsWriter::write(const std::vector<std::pair<std::string, double>>& row) {
  const bool new_file = columns_.empty();
  if (new_file) {
    for (const auto& kv : row) columns_.push_back(kv.first);
  }
  DND_CHECK(row.size() == columns_.size(), "metrics row for '", csv_path_, "' has ", row.size(),
            " values, the file has ", columns_.size(), " columns: delete the file or use a new run folder");
  std::ofstream csv(csv_path_, std::ios::app);
  std::ofstream jsonl(jsonl_path_, std::ios::app);
  DND_CHECK(csv && jsonl, "cannot append to '", csv_path_, "': check that the run folder is writable");
  if (new_file) {
    for (size_t i = 0; i < columns_.size(); ++i) csv << (i ? "," : "") << columns_[i];
    csv << "\n";
  }
  jsonl << "{";
  for (size_t i = 0; i < row.size(); ++i) {
    DND_CHECK(row[i].first == columns_[i], "metrics column ", i, " of '", csv_path_, "' is '", columns_[i],
              "', the row gives '", row[i].first, "'");
    const std::string value = std::isfinite(row[i].second) ? fmt::format("{}", row[i].second) : "null";
    csv << (i ? "," : "") << (std::isfinite(row[i].second) ? value : "nan");
    jsonl << (i ? ", " : "") << '"' << row[i].first << "\": " << value;
  }
  csv << "\n";
  jsonl << "}\n";
  csv.flush();
  jsonl.flush();
  DND_CHECK(csv && jsonl, "writing a row to '", csv_path_, "' failed (disk full?): the run stops here; free space "
            "and run the same command to continue from the last checkpoint");
}

void MetricsWriter::drop_rows_after(double step) {
  // Rows whose first column (the step) exceeds `step`: written after the checkpoint a resumed run starts
  // from, by a process that was stopped before its next checkpoint; and a row cut off by the stop (fewer
  // fields than the header; a JSON line without its closing brace).
  const auto keep = [&](const std::string& path, bool has_header, const auto& first_value) {
    std::ifstream in(path);
    if (!in) return;
    std::string kept, line;
    bool dropped = false, first = true;
    std::ptrdiff_t fields = -1;  // commas of the CSV header
    while (std::getline(in, line)) {
      if (has_header && first) {
        first = false;
        fields = std::count(line.begin(), line.end(), ',');
        kept += line + "\n";
        continue;
      }
      first = false;
      if (line.empty()) continue;
      const bool cut = has_header ? std::count(line.begin(), line.end(), ',') != fields : line.back() != '}';
      if (cut || std::strtod(first_value(line).c_str(), nullptr) > step) {
        dropped = true;
        continue;
      }
      kept += line + "\n";
    }
    in.close();
    if (dropped) write_file_atomically(path, [&](std::ostream& out) { out << kept; });
  };
  keep(csv_path_, true, [](const std::string& line) { return line.substr(0, line.find(',')); });
  keep(jsonl_path_, false, [](const std::string& line) {
    const auto colon = line.find(':');
    return colon == std::string::npos ? std::string() : line.substr(colon + 1);
  });
}

}  // namespace dnd
