// Progress display for long loops and metric files for runs.
#pragma once

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <map>
#include <string>
#include <vector>

namespace dnd {

// Shows "label  step/total  rate/s  ETA  extra". On a terminal the line is redrawn in place (at most 5
// times a second); otherwise (CI, a log file) a plain line is printed every `plain_interval_s` seconds and
// at the end, so logs stay short.
class Progress {
 public:
  Progress(std::string label, int64_t total, int64_t start = 0, double plain_interval_s = 10.0,
           std::FILE* out = stderr);
  // `done` items finished so far (absolute, not an increment); `extra` is appended (e.g. "loss 0.031").
  void update(int64_t done, const std::string& extra = "");
  void finish(const std::string& extra = "");

 private:
  void print(int64_t done, const std::string& extra, bool final);

  std::string label_;
  int64_t total_, start_;
  double plain_interval_s_;
  std::FILE* out_;
  bool tty_;
  std::chrono::steady_clock::time_point t0_, last_print_;
  bool finished_ = false;
};

// Appends rows to <stem>.csv and <stem>.jsonl. The CSV header is written when the file is new; a resumed
// run appends below it. Columns are fixed by the first row; later rows must have the same keys.
class MetricsWriter {
 public:
  explicit MetricsWriter(const std::string& stem);
  void write(const std::vector<std::pair<std::string, double>>& row);
  // Removes the rows whose step (first column) is greater than `step`, from both files.
  void drop_rows_after(double step);

 private:
  std::string csv_path_, jsonl_path_;
  std::vector<std::string> columns_;
};

// "1h02m", "3m05s", "12s".
std::string format_duration(double seconds);

}  // namespace dnd
