#include "experiments/disk_table.h"

#include "experiments/table_runs.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>

#include "eval/disk_eval.h"
#include "eval/periodic_eval.h"
#include "eval/plots.h"
#include "experiments/table_writer.h"
#include "models/disk_model.h"
#include "src/filters/disk_methods.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/progress.h"
#include "src/core/slug.h"
#include "train/trainer.h"

namespace dnd::experiments {
namespace {

namespace fs = std::filesystem;
using namespace eval;

// The table's RMSE per row beside the paper's number, with error bars of two standard errors:
// table_bars.{csv,gp,png}.
void write_bar_chart(const TablePreset& preset, const std::vector<DiskTableRow>& rows) {
  std::vector<std::string> names;
  BarPanel panel{"RMSE (pixels)", {{}, {}}, {{}, {}}};
  for (const auto& r : rows) {
    names.push_back(r.name);
    panel.values[0].push_back(r.rmse);
    panel.errors[0].push_back(2 * r.se);
    // The paper's number is the text's leading value ("0.678 ± 0.050"); none for the references.
    panel.values[1].push_back(r.paper.empty() ? std::nan("") : std::strtod(r.paper.c_str(), nullptr));
    panel.errors[1].push_back(std::nan(""));
  }
  plot_grouped_bars(preset.run_dir, "table_bars",
                    preset.name + " (test split): RMSE per method, error bars 2 standard errors", names,
                    {"this run", "paper (its task and scale)"}, {panel});
}

// Every row's estimates of the first `count` test trajectories overlaid: trajectories/trajectory_NNN.*.
void write_trajectory_overlays(const TablePreset& preset, const std::vector<DiskTableRow>& rows,
                               const std::vector<DiskEvaluation>& evaluations, int64_t count) {
  if (evaluations.empty()) return;
  const auto& frames = evaluations.front().frames;
  std::vector<int64_t> indices;
  for (const auto& f : frames) {
    if (static_cast<int64_t>(indices.size()) >= count) break;
    if (indices.empty() || indices.back() != f.trajectory) indices.push_back(f.trajectory);
  }
  for (const int64_t index : indices) {
    DiskTrackPlot plot;
    plot.title = fmt::format("{}: test trajectory {}, every row", preset.name, index);
    for (const auto& f : frames) {
      if (f.trajectory != index) continue;
      plot.time.push_back(f.time);
      plot.occluded.push_back(f.occluded);
      plot.truth_x.push_back(f.truth_x);
      plot.truth_y.push_back(f.truth_y);
    }
    for (size_t r = 0; r < evaluations.size(); ++r) {
      PlotSeries series{rows[r].name, {}, {}};
      for (const auto& f : evaluations[r].frames) {
        if (f.trajectory != index) continue;
        series.x.push_back(f.estimate_x);
        series.y.push_back(f.estimate_y);
      }
      if (series.x.size() == plot.time.size()) plot.methods.push_back(std::move(series));
    }
    plot_disk_track((fs::path(preset.run_dir) / "trajectories").string(), fmt::format("trajectory_{:03d}", index),
                    plot);
  }
}

// Every column of the table, once: table.md, table.json and table.csv are written from this list.
std::vector<TableColumn> disk_table_columns(const std::vector<DiskTableRow>& rows) {
  const auto row = [&rows](size_t r) -> const DiskTableRow& { return rows[r]; };
  const auto learned = [&rows](size_t r) { return rows[r].parameters > 0; };
  return {
      {"method", "name", [=](size_t r) { return text_cell(row(r).name); }},
      {"kind", "kind", [=](size_t r) { return text_cell(row(r).kind); }},
      {"test RMSE (px)", "rmse_px", [=](size_t r) { return number_cell(row(r).rmse, "{:.3f}"); }},
      {"±", "spread_px", [=](size_t r) { return number_cell(row(r).spread, "{:.3f}"); }},
      {"standard error", "standard_error_px", [=](size_t r) { return number_cell(row(r).se, "{:.3f}"); }},
      {"visible", "rmse_visible_px",
       [=](size_t r) { return number_cell(row(r).rmse_visible, "{:.3f}", !learned(r)); }},
      {"occluded", "rmse_occluded_px",
       [=](size_t r) { return number_cell(row(r).rmse_occluded, "{:.3f}", !learned(r)); }},
      {"val RMSE", "val_rmse_px", [=](size_t r) { return number_cell(row(r).val_rmse, "{:.3f}"); }},
      {"parameters", "parameters", [=](size_t r) { return count_cell(row(r).parameters, !learned(r)); }},
      {"training", "train_seconds", [=](size_t r) { return duration_cell(row(r).train_seconds); }},
      {"paper", "paper", [=](size_t r) { return text_cell(row(r).paper); }},
  };
}

std::string disk_table_note(const TablePreset& preset) {
  return fmt::format(
      "Test split, every row evaluated once with the same evaluation seed; `dnd table {}`. The val RMSE is the "
      "same evaluation on the validation split, on which every choice was made. ± is the mean within-trajectory "
      "std of the per-frame error (the paper's), the standard error is across trajectories; visible / occluded: "
      "the RMSE over the frames where the target is visible / occluded; training time sums the row's chain of "
      "runs. A reference row is no filter: the sensor alone, the process model alone, the truth where visible.",
      preset.path);
}

}  // namespace

std::vector<DiskTableRow> run_disk_table(const TablePreset& preset, const TableOptions& options) {
  const auto rows = select_rows(preset, options.rows);
  train_table_jobs(preset, needed_runs(preset, rows), {-1}, {options.parallel, options.threads, options.quiet});
  for (const auto& r : needed_runs(preset, rows)) {
    const auto folder = table_run_folder(preset, r).string();
    plot_training_curves(folder, preset.name + ": run " + r);
  }
  std::vector<DiskTableRow> results;
  std::vector<DiskEvaluation> evaluations;
  std::vector<MethodSummary> references, val_references;
  for (const auto& row : rows) {
    const auto config = table_run_config(preset, preset.run(row.run));
    const auto checkpoint = train::latest_checkpoint_path(config.train.run_dir);
    const auto row_dir = fs::path(preset.run_dir) / "rows" / slug(row.name);
    DiskTableRow r;
    if (disk_watch_split(config) == "val") {  // the split every choice was made on, for reference
      std::fprintf(stderr, "table: evaluating '%s' on val (%s)\n", row.name.c_str(), checkpoint.c_str());
      const auto val = evaluate_disk_checkpoint(checkpoint, false, "val", preset.eval_trajectories,
                                                (row_dir / "val").string(), row.eval_overrides, row.filter);
      r.val_rmse = val.summary.front().rmse_mean;
      if (val_references.empty()) val_references.assign(val.summary.begin() + 1, val.summary.end());
    }
    std::fprintf(stderr, "table: evaluating '%s' (%s)\n", row.name.c_str(), checkpoint.c_str());
    const auto e = evaluate_disk_checkpoint(checkpoint, false, "test", preset.eval_trajectories, row_dir.string(),
                                            row.eval_overrides, row.filter);
    r.name = row.name;
    r.kind = !row.filter.empty() && filters::disk_filter_is_reference(row.filter) ? "reference" : "filter";
    r.paper = row.paper;
    r.rmse = e.summary.front().rmse_mean;
    r.spread = e.summary.front().spread_mean;
    r.se = e.summary.front().rmse_se;
    r.rmse_visible = e.rmse_visible_frames;
    r.rmse_occluded = e.rmse_occluded_frames;
    auto model = filters::make_disk_model(config);
    r.parameters = models::count_parameters(*model);
    r.train_seconds = table_chain_seconds(preset, row.run, -1);
    results.push_back(r);
    if (references.empty()) references.assign(e.summary.begin() + 1, e.summary.end());
    evaluations.push_back(e);
  }
  // Dead reckoning; and the truth where the target is visible with dead reckoning through occlusions.
  const std::vector<std::string> reference_names{"Process model (dead reckoning)", "Truth where visible"};
  for (size_t i = 0; i < references.size() && i < reference_names.size(); ++i) {
    DiskTableRow r;
    r.name = reference_names[i];
    r.kind = "reference";
    r.rmse = references[i].rmse_mean;
    r.spread = references[i].spread_mean;
    r.se = references[i].rmse_se;
    if (i < val_references.size()) r.val_rmse = val_references[i].rmse_mean;
    results.push_back(r);
  }

  write_table_files(preset.run_dir, disk_table_columns(results), results.size(),
                    {{"table", preset.name}, {"preset", preset.path}, {"split", "test"}}, disk_table_note(preset));
  write_bar_chart(preset, results);
  write_trajectory_overlays(preset, results, evaluations, 3);
  return results;
}

std::string disk_table_markdown(const TablePreset& preset, const std::vector<DiskTableRow>& rows) {
  return table_markdown(disk_table_columns(rows), rows.size(), disk_table_note(preset));
}

}  // namespace dnd::experiments
