#include "eval/plots.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "src/core/check.h"
#include "src/core/atomic_file.h"
#include "src/core/slug.h"

namespace dnd::eval {
namespace {

namespace fs = std::filesystem;

// Colour-blind-safe qualitative colours (Paul Tol's "bright" and "muted" sets), cycled per series.
const char* const kColours[] = {"#4477aa", "#ee6677", "#228833", "#ccbb44", "#66ccee", "#aa3377",
                                "#bbbbbb", "#332288", "#117733", "#882255", "#44aa99", "#999933"};
constexpr size_t kColourCount = sizeof(kColours) / sizeof(kColours[0]);

const char* colour(size_t i) {
  return kColours[i % kColourCount];
}

// `text` between two `quote` characters, each `quote` inside written as `escaped`.
std::string enclosed(const std::string& text, char quote, const std::string& escaped) {
  std::string out(1, quote);
  for (char c : text) out += c == quote ? escaped : std::string(1, c);
  return out + quote;
}
std::string quoted(const std::string& text) { return enclosed(text, '\'', "''"); }            // gnuplot
std::string shell_quoted(const std::string& text) { return enclosed(text, '\'', "'\\''"); }  // POSIX shell
std::string csv_label(const std::string& text) { return enclosed(text, '"', "\"\""); }       // CSV
// A CSV number, NaN where it is missing.
std::string csv_number(double v) {
  return std::isfinite(v) ? fmt::format("{:.6g}", v) : std::string("NaN");
}

// A column name from a label; "series" for a label without letters or digits.
std::string column_name(const std::string& label) {
  const std::string name = slug(label);
  return name.empty() ? "series" : name;
}

const char* kPreamble =
    "set datafile separator ','\n"
    "set datafile missing 'NaN'\n"
    "set termoption noenhanced\n"
    "set grid\n";

struct Range {
  double lo = std::numeric_limits<double>::infinity(), hi = -std::numeric_limits<double>::infinity();
  void add(double v) {
    if (!std::isfinite(v)) return;
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  void add(const std::vector<double>& values) {
    for (double v : values) add(v);
  }
  // [lo, hi] widened by `margin` of its span (at least `minimum` wide); [0, 1] when empty.
  Range padded(double margin, double minimum) const {
    if (!(lo <= hi)) return {0.0, 1.0};
    const double span = std::max(hi - lo, minimum);
    const double mid = (lo + hi) / 2;
    return {mid - span * (0.5 + margin), mid + span * (0.5 + margin)};
  }
};

// The rows of a CSV file (header first), split at commas; none if the file cannot be read.
std::vector<std::vector<std::string>> read_csv(const fs::path& path) {
  std::vector<std::vector<std::string>> rows;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> fields;
    std::stringstream ss(line);
    std::string field;
    while (std::getline(ss, field, ',')) fields.push_back(field);
    if (!fields.empty()) rows.push_back(std::move(fields));
  }
  return rows;
}

}  // namespace

bool render_gnuplot(const std::string& dir, const std::string& name, const std::string& script) {
  const fs::path folder(dir);
  fs::create_directories(folder);
  write_text_atomically((folder / (name + ".gp")).string(), script);
  static const bool available = std::system("command -v gnuplot > /dev/null 2>&1") == 0;
  if (!available) {
    static bool noted = false;
    if (!noted) {
      std::fprintf(stderr,
                   "plots: gnuplot not found, PNGs are not drawn (install gnuplot-nox; the .gp scripts "
                   "beside the CSVs are ready)\n");
      noted = true;
    }
    return false;
  }
  const std::string command = "cd " + shell_quoted(folder.string()) + " && gnuplot " +
                              shell_quoted(name + ".gp") + " > " + shell_quoted(name + ".gnuplot.log") +
                              " 2>&1";
  DND_CHECK(std::system(command.c_str()) == 0, "gnuplot failed on ", (folder / (name + ".gp")).string(),
            "; see ", (folder / (name + ".gnuplot.log")).string());
  fs::remove(folder / (name + ".gnuplot.log"));
  return true;
}

void plot_disk_track(const std::string& dir, const std::string& name, const DiskTrackPlot& plot) {
  const size_t n = plot.time.size();
  DND_CHECK(plot.occluded.size() == n && plot.truth_x.size() == n && plot.truth_y.size() == n,
            "plot_disk_track ", name, ": time, occluded and truth need one entry per frame");
  for (const auto& m : plot.methods) {
    DND_CHECK(m.x.size() == n && m.y.size() == n, "plot_disk_track ", name, ": method '", m.label,
              "' needs one x and y per frame");
  }
  const fs::path folder(dir);
  fs::create_directories(folder);
  std::string csv = "t,occluded,truth_x,truth_y";
  for (const auto& m : plot.methods) csv += fmt::format(",{0}_x,{0}_y", column_name(m.label));
  csv += "\n";
  Range x_range, y_range, error_range;
  x_range.add(plot.truth_x);
  y_range.add(plot.truth_y);
  for (size_t i = 0; i < n; ++i) {
    csv += fmt::format("{},{},{},{}", plot.time[i], plot.occluded[i] ? 1 : 0, csv_number(plot.truth_x[i]),
                       csv_number(plot.truth_y[i]));
    for (const auto& m : plot.methods) {
      csv += "," + csv_number(m.x[i]) + "," + csv_number(m.y[i]);
      x_range.add(m.x[i]);
      y_range.add(m.y[i]);
      error_range.add(std::hypot(m.x[i] - plot.truth_x[i], m.y[i] - plot.truth_y[i]));
    }
    csv += "\n";
  }
  write_text_atomically((folder / (name + ".csv")).string(), csv);

  const auto xr = x_range.padded(0.05, 10), yr = y_range.padded(0.05, 10);
  const double t0 = n ? static_cast<double>(plot.time.front()) : 0,
               t1 = n ? static_cast<double>(plot.time.back()) : 1;
  const double error_top = std::isfinite(error_range.hi) ? std::max(1.0, error_range.hi * 1.05) : 1.0;
  const std::string data = quoted(name + ".csv");
  auto method_lines = [&](const std::string& using_columns) {
    std::string out;
    for (size_t m = 0; m < plot.methods.size(); ++m) {
      const size_t cx = 5 + 2 * m, cy = cx + 1;
      std::string u = using_columns;
      for (auto [from, to] : {std::pair<std::string, size_t>{"MX", cx}, {"MY", cy}}) {
        for (size_t p = u.find(from); p != std::string::npos; p = u.find(from))
          u.replace(p, 2, std::to_string(to));
      }
      out += fmt::format(", \\\n     {} every ::1 using {} with lines lw 1.5 lc rgb '{}' title {}", data, u,
                         colour(m), quoted(plot.methods[m].label));
    }
    return out;
  };
  // The occluded frames as grey bands over the whole height of a panel [lo, hi].
  auto shading = [&](double lo, double hi) {
    return fmt::format(
        "{} every ::1 using 1:($2 > 0 ? {} : 1/0):(0.5):({}) with boxxyerror fs solid 0.25 "
        "noborder lc rgb '#bbbbbb' notitle",
        data, (lo + hi) / 2, (hi - lo) / 2);
  };
  std::string gp = fmt::format(
      "# {}: the disk trajectory in {} with every method overlaid (gnuplot {}.gp)\n"
      "set terminal pngcairo size 1400,1000 font 'Sans,10'\n"
      "set output '{}.png'\n",
      plot.title, name + ".csv", name, name);
  gp += kPreamble;
  gp += fmt::format("set multiplot layout 2,2 title {} noenhanced\n", quoted(plot.title));
  gp += fmt::format(
      "set title 'path in the image plane (y downwards, as in the frames)'\nset key below horizontal\n"
      "set xlabel 'x (pixels)'\nset ylabel 'y (pixels)'\nset size ratio -1\n"
      "set xrange [{}:{}]\nset yrange [{}:{}]\n"
      "plot {} every ::1 using 3:4 with lines lw 2.5 lc rgb '#222222' title 'truth', \\\n"
      "     {} every ::1 using ($2 > 0 ? $3 : 1/0):4 with points pt 6 ps 1.2 lc rgb '#777777' title "
      "'occluded'{}\n"
      "set size noratio\nunset key\n",
      xr.lo, xr.hi, yr.hi, yr.lo, data, data, method_lines("MX:MY"));
  for (const auto& [axis, column, range] : {std::tuple<std::string, int, Range>{"x", 3, xr}, {"y", 4, yr}}) {
    gp += fmt::format(
        "set title '{0} over time (grey: occluded frames)'\n"
        "set xlabel 'frame t'\nset ylabel '{0} (pixels)'\n"
        "set xrange [{1}:{2}]\nset yrange [{3}:{4}]\n"
        "plot {5}, \\\n     {6} every ::1 using 1:{7} with lines lw 2.5 lc rgb '#222222' title 'truth'{8}\n",
        axis, t0 - 0.5, t1 + 0.5, range.lo, range.hi, shading(range.lo, range.hi), data, column,
        method_lines(axis == "x" ? "1:MX" : "1:MY"));
  }
  gp += fmt::format(
      "set title 'error over time (grey: occluded frames)'\nset xlabel 'frame t'\nset ylabel 'error (pixels)'\n"
      "set xrange [{}:{}]\nset yrange [0:{}]\nplot {}{}\nunset multiplot\n",
      t0 - 0.5, t1 + 0.5, error_top, shading(0, error_top),
      method_lines("1:(sqrt(($MX-$3)**2 + ($MY-$4)**2))"));
  render_gnuplot(dir, name, gp);
}

void plot_training_curves(const std::string& run_dir, const std::string& title) {
  const fs::path folder(run_dir);
  const auto metrics = read_csv(folder / "metrics.csv");
  if (metrics.size() < 2) return;  // no row yet
  const auto column = [](const std::vector<std::string>& header, const std::string& name) -> size_t {
    const auto it = std::find(header.begin(), header.end(), name);
    return it == header.end() ? 0 : static_cast<size_t>(it - header.begin()) + 1;  // gnuplot counts from 1
  };
  const size_t step = column(metrics.front(), "step"), loss = column(metrics.front(), "loss"),
               lr = column(metrics.front(), "lr");
  if (!step || !loss || !lr) return;
  const auto progress = read_csv(folder / "eval_progress.csv");
  const bool has_progress = progress.size() >= 2 && column(progress.front(), "step") > 0;
  // The task's monitored values (train/trainer.h): every column after the trainer's last, samples_per_s.
  std::vector<size_t> monitored;
  for (size_t c = column(metrics.front(), "samples_per_s"); c > 0 && c < metrics.front().size(); ++c) {
    monitored.push_back(c);
  }
  const int panels = 2 + (has_progress ? 1 : 0) + (monitored.empty() ? 0 : 1);
  std::string gp = fmt::format(
      "# Training curves of {} from metrics.csv and eval_progress.csv (gnuplot training.gp)\n"
      "set terminal pngcairo size 900,{} font 'Sans,10'\nset output 'training.png'\n",
      run_dir, 60 + 280 * panels);
  gp += kPreamble;
  gp += fmt::format("set multiplot layout {},1 title {} noenhanced\nset xlabel 'optimiser step'\n", panels,
                    quoted(title));
  gp += fmt::format(
      "set title 'training loss (mean over each logging interval)'\nset ylabel 'loss'\nset logscale y\n"
      "plot 'metrics.csv' every ::1 using {}:{} with lines lw 1.5 lc rgb '{}' notitle\nunset logscale y\n"
      "set title 'learning rate'\nset ylabel 'learning rate'\n"
      "plot 'metrics.csv' every ::1 using {}:{} with lines lw 1.5 lc rgb '{}' notitle\n",
      step, loss, colour(0), step, lr, colour(1));
  if (has_progress) {
    const auto& header = progress.front();
    const size_t progress_step = column(header, "step");
    std::string lines;
    for (size_t c = 0; c < header.size(); ++c) {
      if (c + 1 == progress_step) continue;
      lines += fmt::format(
          "{}'eval_progress.csv' every ::1 using {}:{} with linespoints lw 1.5 pt 7 ps 0.6 lc rgb "
          "'{}' title {}",
          lines.empty() ? "" : ", \\\n     ", progress_step, c + 1, colour(c), quoted(header[c]));
    }
    gp +=
        "set title 'periodic evaluation of the EMA weights (eval_progress.csv)'\nset ylabel 'metric'\n"
        "set yrange [0:*]\nplot " +
        lines + "\n";
  }
  if (!monitored.empty()) {
    std::string lines;
    for (const size_t c : monitored) {
      lines += fmt::format("{}'metrics.csv' every ::1 using {}:{} with lines lw 1.5 lc rgb '{}' title {}",
                           lines.empty() ? "" : ", \\\n     ", step, c + 1, colour(c), quoted(metrics.front()[c]));
    }
    gp += "set title 'learned values the task reports (metrics.csv)'\nset ylabel 'value'\nset yrange [*:*]\nplot " +
          lines + "\n";
  }
  gp += "unset multiplot\n";
  render_gnuplot(run_dir, "training", gp);
}

void plot_paths_metres(const std::string& dir, const std::string& name, const std::string& title,
                       const PlotSeries& truth, const std::vector<PlotSeries>& methods) {
  std::vector<const PlotSeries*> all{&truth};
  for (const auto& m : methods) all.push_back(&m);
  size_t rows = 0;
  for (const auto* s : all) {
    DND_CHECK(s->x.size() == s->y.size(), "plot_paths_metres ", name, ": '", s->label, "' has ", s->x.size(),
              " x and ", s->y.size(), " y values");
    rows = std::max(rows, s->x.size());
  }
  std::string csv;
  for (size_t s = 0; s < all.size(); ++s) {
    csv += fmt::format("{0}_x,{0}_y", column_name(all[s]->label)) + (s + 1 < all.size() ? "," : "\n");
  }
  for (size_t i = 0; i < rows; ++i) {
    for (size_t s = 0; s < all.size(); ++s) {
      const bool has = i < all[s]->x.size();
      csv += (has ? csv_number(all[s]->x[i]) + "," + csv_number(all[s]->y[i]) : std::string("NaN,NaN")) +
             (s + 1 < all.size() ? "," : "\n");
    }
  }
  fs::create_directories(dir);
  write_text_atomically((fs::path(dir) / (name + ".csv")).string(), csv);
  // Equal scales on both axes (metres are metres); the canvas follows the paths' aspect within limits.
  Range x_range, y_range;
  for (const auto* s : all) {
    x_range.add(s->x);
    y_range.add(s->y);
  }
  const auto xr = x_range.padded(0.05, 1.0), yr = y_range.padded(0.05, 1.0);
  const double aspect = std::clamp((yr.hi - yr.lo) / (xr.hi - xr.lo), 0.3, 1.5);
  const int height = static_cast<int>(140 + 20 * all.size() / 2 + 760 * aspect);
  const std::string data = quoted(name + ".csv");
  std::string gp = fmt::format(
      "# {}: planar paths in metres from {}.csv (gnuplot {}.gp)\n"
      "set terminal pngcairo size 900,{} font 'Sans,10'\nset output '{}.png'\n",
      title, name, name, height, name);
  gp += kPreamble;
  gp += fmt::format(
      "set title {} noenhanced\nset xlabel 'x (m, forward at the start)'\nset ylabel 'y (m, left)'\n"
      "set size ratio -1\nset xrange [{}:{}]\nset yrange [{}:{}]\nset key below horizontal\nplot ",
      quoted(title), xr.lo, xr.hi, yr.lo, yr.hi);
  for (size_t s = 0; s < all.size(); ++s) {
    const size_t cx = 1 + 2 * s, cy = cx + 1, last = all[s]->x.size();
    const std::string c = s == 0 ? "#222222" : colour(s - 1);
    gp += fmt::format(
        "{}{} every ::1 using {}:{} with lines lw {} lc rgb '{}' title {}, \\\n"
        "     {} every ::1::1 using {}:{} with points pt 7 ps 1.4 lc rgb '{}' notitle, \\\n"
        "     {} every ::{}::{} using {}:{} with points pt 9 ps 1.6 lc rgb '{}' notitle",
        s ? ", \\\n     " : "", data, cx, cy, s == 0 ? 2.5 : 1.5, c, quoted(all[s]->label), data, cx, cy, c,
        data, last, last, cx, cy, c);
  }
  gp +=
      ", \\\n     NaN with points pt 7 lc rgb '#222222' title 'start', NaN with points pt 9 lc rgb "
      "'#222222' title 'end'\n";
  render_gnuplot(dir, name, gp);
}

void plot_grouped_bars(const std::string& dir, const std::string& name, const std::string& title,
                       const std::vector<std::string>& categories, const std::vector<std::string>& series,
                       const std::vector<BarPanel>& panels) {
  for (const auto& p : panels) {
    DND_CHECK(p.values.size() == series.size() && (p.errors.empty() || p.errors.size() == series.size()),
              "plot_grouped_bars ", name, ": panel '", p.ylabel, "' needs one value row per series");
    for (size_t s = 0; s < series.size(); ++s) {
      DND_CHECK(p.values[s].size() == categories.size() &&
                    (p.errors.empty() || p.errors[s].size() == categories.size()),
                "plot_grouped_bars ", name, ": series '", series[s], "' needs one value per category");
    }
  }
  std::string csv = "category";
  for (size_t p = 0; p < panels.size(); ++p) {
    for (const auto& s : series) {
      const auto col = column_name(panels[p].ylabel) + "__" + column_name(s);
      csv += "," + col + (panels[p].errors.empty() ? "" : "," + col + "__error");
    }
  }
  csv += "\n";
  for (size_t c = 0; c < categories.size(); ++c) {
    csv += csv_label(categories[c]);
    for (const auto& p : panels) {
      for (size_t s = 0; s < series.size(); ++s) {
        csv += "," + csv_number(p.values[s][c]) + (p.errors.empty() ? "" : "," + csv_number(p.errors[s][c]));
      }
    }
    csv += "\n";
  }
  fs::create_directories(dir);
  write_text_atomically((fs::path(dir) / (name + ".csv")).string(), csv);
  const std::string data = quoted(name + ".csv");
  const double width = 0.8 / static_cast<double>(std::max<size_t>(1, series.size()));
  std::string gp = fmt::format(
      "# {}: grouped bars from {}.csv (gnuplot {}.gp)\n"
      "set terminal pngcairo size {},{} font 'Sans,10'\nset output '{}.png'\n",
      title, name, name,
      std::max<size_t>(700, 200 + 60 * categories.size() * std::max<size_t>(1, series.size()) / 2),
      300 + 360 * panels.size(), name);
  gp += kPreamble;
  gp += fmt::format(
      "set multiplot layout {},1 title {} noenhanced\n"
      "set style fill solid 0.7 border -1\nset boxwidth {}\nset yrange [0:*]\nset grid noxtics\n"
      "set xtics rotate by -30 left noenhanced\nset bmargin 8\nset key below horizontal\n",
      panels.size(), quoted(title), width);
  size_t column = 2;
  for (const auto& p : panels) {
    gp += fmt::format("set ylabel {}\nplot ", quoted(p.ylabel));
    for (size_t s = 0; s < series.size(); ++s) {
      const double offset = (static_cast<double>(s) - (static_cast<double>(series.size()) - 1) / 2) * width;
      gp += fmt::format("{}{} every ::1 using ($0{:+.4f}):{}{} with boxes lc rgb '{}' title {}",
                        s ? ", \\\n     " : "", data, offset, column, s == 0 ? ":xtic(1)" : "", colour(s),
                        quoted(series[s]));
      if (!p.errors.empty()) {
        gp += fmt::format(
            ", \\\n     {} every ::1 using ($0{:+.4f}):{}:{} with yerrorbars lc rgb 'black' pt 0 notitle",
            data, offset, column, column + 1);
      }
      column += p.errors.empty() ? 1 : 2;
    }
    gp += "\n";
  }
  gp += "unset multiplot\n";
  render_gnuplot(dir, name, gp);
}

void plot_reliability(const std::string& dir, const std::string& name, const std::string& title,
                      const std::vector<double>& expected, const std::vector<PlotSeries>& series) {
  std::string csv = "expected";
  for (const auto& s : series) {
    DND_CHECK(s.y.size() == expected.size(), "plot_reliability ", name, ": series '", s.label, "' has ", s.y.size(),
              " values for ", expected.size(), " levels");
    csv += "," + column_name(s.label);
  }
  csv += "\n";
  for (size_t i = 0; i < expected.size(); ++i) {
    csv += csv_number(expected[i]);
    for (const auto& s : series) csv += "," + csv_number(s.y[i]);
    csv += "\n";
  }
  fs::create_directories(dir);
  write_text_atomically((fs::path(dir) / (name + ".csv")).string(), csv);
  std::string gp = fmt::format(
      "# {}: observed against expected coverage from {}.csv (gnuplot {}.gp)\n"
      "set terminal pngcairo size 640,560 font 'Sans,10'\nset output '{}.png'\n",
      title, name, name, name);
  gp += kPreamble;
  gp += fmt::format(
      "set title {} noenhanced\nset xlabel 'expected coverage (probability of the central region)'\n"
      "set ylabel 'observed coverage (fraction of steps)'\nset xrange [0:1]\nset yrange [0:1]\n"
      "set key left top\nplot x with lines dt 2 lc rgb 'black' title 'calibrated'",
      quoted(title));
  for (size_t s = 0; s < series.size(); ++s) {
    gp += fmt::format(", \\\n     {} every ::1 using 1:{} with linespoints lc rgb '{}' title {}", quoted(name + ".csv"),
                      s + 2, colour(s), quoted(series[s].label));
  }
  gp += "\n";
  render_gnuplot(dir, name, gp);
}

}  // namespace dnd::eval
