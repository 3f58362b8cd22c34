// Figures for papers: each is a CSV of its data and a gnuplot script beside it (DIR/NAME.csv, DIR/NAME.gp),
// rendered to DIR/NAME.png with gnuplot's cairo terminal where gnuplot is installed (Debian gnuplot-nox).
// The scripts read their CSV by relative name, so `cd DIR && gnuplot NAME.gp` re-plots an edited script.
// Without gnuplot the CSV and the script are still written and one note per process goes to stderr.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dnd::eval {

// One curve: a label and its points.
struct PlotSeries {
  std::string label;
  std::vector<double> x, y;
};

// Writes DIR/NAME.gp and runs gnuplot on it in DIR. Returns whether DIR/NAME.png was drawn. Throws
// dnd::Error naming the script when gnuplot is installed but fails.
bool render_gnuplot(const std::string& dir, const std::string& name, const std::string& script);

// One disk trajectory with every method overlaid: the path in the image plane (pixels, zoomed to its extent,
// y downwards as in the frames), x(t) and y(t) with the occluded frames shaded, and each method's error
// sqrt(dx^2 + dy^2) over time. `methods[m].x / .y` hold the estimated x and y per frame of `time`.
struct DiskTrackPlot {
  std::string title;
  std::vector<int64_t> time;  // frame indices t
  std::vector<bool> occluded;
  std::vector<double> truth_x, truth_y;
  std::vector<PlotSeries> methods;
};
void plot_disk_track(const std::string& dir, const std::string& name, const DiskTrackPlot& plot);

// Training curves of a run folder from its metrics.csv (loss, learning rate) and eval_progress.csv (every
// metric column, where the file exists): RUN_DIR/training.{gp,png}.
void plot_training_curves(const std::string& run_dir, const std::string& title);

// Planar paths in metres (x forward, y left), the truth first; start and end of every path are marked.
void plot_paths_metres(const std::string& dir, const std::string& name, const std::string& title,
                       const PlotSeries& truth, const std::vector<PlotSeries>& methods);

// A reliability diagram: per series the observed coverage (y) of the belief's central region of each
// expected probability (x, the same for every series), beside the diagonal of a calibrated belief.
void plot_reliability(const std::string& dir, const std::string& name, const std::string& title,
                      const std::vector<double>& expected, const std::vector<PlotSeries>& series);

// Grouped bar charts, one panel per entry of `panels`: values[p][s][c] is series s (a method) at category c
// (e.g. a fold) in panel p, with optional error bars errors[p][s][c] (empty = none).
struct BarPanel {
  std::string ylabel;
  std::vector<std::vector<double>> values, errors;
};
void plot_grouped_bars(const std::string& dir, const std::string& name, const std::string& title,
                       const std::vector<std::string>& categories, const std::vector<std::string>& series,
                       const std::vector<BarPanel>& panels);

}  // namespace dnd::eval
