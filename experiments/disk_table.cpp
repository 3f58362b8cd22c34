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
#include "experiments/table_checks.h"
#include "experiments/table_writer.h"
#include "models/disk_model.h"
#include "src/filters/disk_methods.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/progress.h"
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
  const auto nll = [=](size_t r, bool occluded) {
    const auto& x = row(r);
    return number_cell((occluded ? x.belief_occluded : x.belief_visible).nll(), "{:.2f}", !x.has_belief);
  };
  const auto coverage = [=](size_t r, bool occluded, bool two_sigma) {
    const auto& b = occluded ? row(r).belief_occluded : row(r).belief_visible;
    return number_cell(100 * (two_sigma ? b.coverage_2sigma() : b.coverage_1sigma()), "{:.0f} %", !row(r).has_belief);
  };
  return {
      {"method", "name", [=](size_t r) { return text_cell(row(r).name + (row(r).warning.empty() ? "" : " ⚠")); }},
      {"kind", "kind", [=](size_t r) { return text_cell(row(r).kind); }},
      {"test RMSE (px)", "rmse_px", [=](size_t r) { return number_cell(row(r).rmse, "{:.3f}"); }},
      {"±", "spread_px", [=](size_t r) { return number_cell(row(r).spread, "{:.3f}"); }},
      {"SE", "standard_error_px", [=](size_t r) { return number_cell(row(r).se, "{:.3f}"); }},
      {"", "seed_standard_error_px", [=](size_t r) { return number_cell(row(r).seed_se, "{}"); }},
      {"", "trajectory_standard_error_px", [=](size_t r) { return number_cell(row(r).trajectory_se, "{}"); }},
      {"seeds", "seeds", [=](size_t r) { return count_cell(static_cast<int64_t>(row(r).test_scores.size()), false); }},
      {"visible", "rmse_visible_px",
       [=](size_t r) { return number_cell(row(r).rmse_visible, "{:.3f}", !learned(r)); }},
      {"occluded", "rmse_occluded_px",
       [=](size_t r) { return number_cell(row(r).rmse_occluded, "{:.3f}", !learned(r)); }},
      {"val RMSE", "val_rmse_px", [=](size_t r) { return number_cell(row(r).val_rmse, "{:.3f}"); }},
      {"NLL vis", "belief_nll_visible", [=](size_t r) { return nll(r, false); }},
      {"1σ vis", "belief_coverage_1sigma_visible", [=](size_t r) { return coverage(r, false, false); }},
      {"2σ vis", "belief_coverage_2sigma_visible", [=](size_t r) { return coverage(r, false, true); }},
      {"NLL occ", "belief_nll_occluded", [=](size_t r) { return nll(r, true); }},
      {"1σ occ", "belief_coverage_1sigma_occluded", [=](size_t r) { return coverage(r, true, false); }},
      {"2σ occ", "belief_coverage_2sigma_occluded", [=](size_t r) { return coverage(r, true, true); }},
      {"parameters", "parameters", [=](size_t r) { return count_cell(row(r).parameters, !learned(r)); }},
      {"training", "train_seconds", [=](size_t r) { return duration_cell(row(r).train_seconds); }},
      {"paper", "paper", [=](size_t r) { return text_cell(row(r).paper); }},
      {"", "per_seed",
       [=](size_t r) {
         const auto& x = row(r);
         std::vector<double> test, val;
         for (const auto& s : x.test_scores) test.push_back(summarize_seeds({s}).mean);
         for (const auto& s : x.val_scores) val.push_back(summarize_seeds({s}).mean);
         return TableCell{{{"rmse_px", test}, {"val_rmse_px", val}}, ""};
       },
       false},
      {"", "warning", [=](size_t r) { return text_cell(row(r).warning); }},
  };
}

std::string disk_table_note(const TablePreset& preset, const std::vector<DiskTableRow>& rows) {
  std::string note = fmt::format(
      "{}. Test split, every row evaluated once per seed ({} seed(s)) with the same evaluation seed; `dnd table {}`. "
      "RMSE: the mean over seeds and test trajectories; SE: sqrt(seed SE^2 + trajectory SE^2) "
      "(experiments/table_statistics.h). The val RMSE is the same evaluation on the validation split, on which "
      "every choice was made. ± is the mean within-trajectory std of the per-frame error (the paper's); visible / "
      "occluded: the RMSE over the frames where the target is visible / occluded. NLL and the 1σ / 2σ coverage "
      "(ideal 39 % / 86 %) score the Gaussian of the row's belief on visible (vis) and occluded (occ) frames "
      "(DnD: {} reverse-diffusion samples per step; eval/belief_scores.h); a row without a belief has none. "
      "Training time sums the row's chain of runs, every grid point and seed. A reference row is no filter: the "
      "sensor alone, the process model alone, the truth where visible.\n",
      preset.name, preset.run_seeds().size(), preset.path, preset.belief_samples);
  const auto claims = disk_claim_lines(preset, rows);
  if (!claims.empty()) note += "\n## Claimed orderings: paired differences (per seed and test trajectory)\n\n" + claims;
  return note + suspect_rows_markdown(rows) +
         table_grid_markdown(preset, needed_runs(preset, produced_row_specs(preset, rows)), {-1},
                             final_val_scores(preset, rows,
                                              [](const DiskTableRow& r) { return std::vector<double>{r.val_rmse}; }));
}

// The test trajectories every row's estimates are overlaid for (trajectories/), and whose frames a row's
// recorded evaluation keeps.
constexpr int64_t kOverlayTrajectories = 3;

// What the table reads of an evaluation, as recorded (experiments/table_runs.h): the trajectories' scores,
// the summary, the visible and occluded RMSE, the belief sums and the frames of the first
// `frame_trajectories` trajectories; read back exactly.
nlohmann::json recorded_disk_evaluation(const DiskEvaluation& e, int64_t frame_trajectories) {
  nlohmann::json trajectories = nlohmann::json::array(), summary = nlohmann::json::array(),
                 frames = nlohmann::json::array();
  for (const auto& t : e.trajectories) {
    trajectories.push_back({t.index, t.rmse, t.spread, t.dead_reckoning_rmse, t.reference_rmse, t.occluded_frames});
  }
  for (const auto& m : e.summary) summary.push_back({m.method, m.rmse_mean, m.spread_mean, m.rmse_se});
  std::vector<int64_t> kept;
  for (const auto& f : e.frames) {
    if (kept.empty() || kept.back() != f.trajectory) kept.push_back(f.trajectory);
    if (static_cast<int64_t>(kept.size()) > frame_trajectories) break;
    frames.push_back({f.trajectory, f.time, f.truth_x, f.truth_y, f.estimate_x, f.estimate_y, f.occluded});
  }
  return {{"checkpoint", e.checkpoint},
          {"step", e.step},
          {"trajectories", trajectories},
          {"summary", summary},
          {"frames", frames},
          {"rmse_visible_frames", e.rmse_visible_frames},
          {"rmse_occluded_frames", e.rmse_occluded_frames},
          {"has_belief", e.has_belief},
          {"belief_visible", belief_sums_json(e.belief_visible)},
          {"belief_occluded", belief_sums_json(e.belief_occluded)}};
}

DiskEvaluation disk_evaluation_from_record(const nlohmann::json& j, const std::string& origin) {
  DiskEvaluation e;
  try {
    e.checkpoint = j.at("checkpoint").get<std::string>();
    e.step = j.at("step").get<int64_t>();
    for (const auto& t : j.at("trajectories")) {
      e.trajectories.push_back({t.at(0).get<int64_t>(), t.at(1).get<double>(), t.at(2).get<double>(),
                                t.at(3).get<double>(), t.at(4).get<double>(), t.at(5).get<int64_t>()});
    }
    for (const auto& m : j.at("summary")) {
      e.summary.push_back({m.at(0).get<std::string>(), m.at(1).get<double>(), m.at(2).get<double>(),
                           m.at(3).get<double>()});
    }
    for (const auto& f : j.at("frames")) {
      e.frames.push_back({f.at(0).get<int64_t>(), f.at(1).get<int64_t>(), f.at(2).get<float>(), f.at(3).get<float>(),
                          f.at(4).get<float>(), f.at(5).get<float>(), f.at(6).get<bool>()});
    }
    e.rmse_visible_frames = j.at("rmse_visible_frames").get<double>();
    e.rmse_occluded_frames = j.at("rmse_occluded_frames").get<double>();
    e.has_belief = j.at("has_belief").get<bool>();
    e.belief_visible = belief_sums_from_json(j.at("belief_visible"), origin);
    e.belief_occluded = belief_sums_from_json(j.at("belief_occluded"), origin);
  } catch (const nlohmann::json::exception& error) {
    throw Error(str_cat(origin, ": malformed recorded evaluation (", error.what(), "); delete it to evaluate again"));
  }
  DND_CHECK(!e.summary.empty(), origin, ": a recorded evaluation without its summary; delete it to evaluate again");
  return e;
}

// The row's recorded evaluations of every seed into `r`; the first seed's test evaluation is returned for
// the references and the overlays. `val_references` gets the references of the first val evaluation.
DiskEvaluation read_row_seeds(const TablePreset& preset, const TableRowSpec& row, DiskTableRow& r,
                              std::vector<MethodSummary>& val_references) {
  DiskEvaluation first;
  std::vector<double> spread, visible, occluded;
  for (const int64_t seed : preset.run_seeds()) {
    const auto recorded = recorded_row_evaluation(preset, row, seed, -1);
    const auto where = (table_row_folder(preset, row, seed, -1) / "table_evaluation.json").string();
    DND_CHECK(recorded, "table: row '", row.name, "' seed ", seed, " has no recorded evaluation (", where, ")");
    if (recorded->contains("val")) {
      const auto val = disk_evaluation_from_record(recorded->at("val"), where);
      if (val_references.empty()) val_references.assign(val.summary.begin() + 1, val.summary.end());
      r.val_scores.emplace_back();
      for (const auto& t : val.trajectories) r.val_scores.back().push_back(t.rmse);
    }
    auto e = disk_evaluation_from_record(recorded->at("test"), where);
    r.test_scores.emplace_back();
    for (const auto& t : e.trajectories) r.test_scores.back().push_back(t.rmse);
    spread.push_back(e.summary.front().spread_mean);
    visible.push_back(e.rmse_visible_frames);
    occluded.push_back(e.rmse_occluded_frames);
    r.has_belief = e.has_belief;
    r.belief_visible.add(e.belief_visible);
    r.belief_occluded.add(e.belief_occluded);
    if (r.test_scores.size() == 1) first = std::move(e);
  }
  const auto mean = [](const std::vector<double>& v) { return summarize_seeds({v}).mean; };
  const auto test = summarize_seeds(r.test_scores);
  r.rmse = test.mean;
  r.se = test.se;
  r.seed_se = test.seed_se;
  r.trajectory_se = test.unit_se;
  r.spread = mean(spread);
  r.rmse_visible = mean(visible);
  r.rmse_occluded = mean(occluded);
  if (!r.val_scores.empty()) r.val_rmse = summarize_seeds(r.val_scores).mean;
  return first;
}

}  // namespace

void evaluate_disk_table_row(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold) {
  DND_CHECK(fold == -1, preset.path, ": the disk table has no folds (asked for fold ", fold, ")");
  const auto config = table_job_config(preset, table_final_job(row.run, seed, -1));
  const auto checkpoint = train::latest_checkpoint_path(config.train.run_dir);
  const auto row_dir = table_row_folder(preset, row, seed, -1);
  nlohmann::json results;
  if (disk_watch_split(config) == "val") {
    std::fprintf(stderr, "table: evaluating '%s' on val (%s)\n", row.name.c_str(), checkpoint.c_str());
    results["val"] = recorded_disk_evaluation(
        evaluate_disk_checkpoint(checkpoint, false, "val", preset.eval_trajectories, (row_dir / "val").string(),
                                 row.eval_overrides, row.filter),
        0);
  }
  auto test_overrides = row.eval_overrides;
  if (preset.belief_samples > 0)
    test_overrides.push_back("diffusion.belief_samples=" + std::to_string(preset.belief_samples));
  std::fprintf(stderr, "table: evaluating '%s' (%s)\n", row.name.c_str(), checkpoint.c_str());
  results["test"] = recorded_disk_evaluation(
      evaluate_disk_checkpoint(checkpoint, false, "test", preset.eval_trajectories, row_dir.string(), test_overrides,
                               row.filter),
      kOverlayTrajectories);
  record_row_evaluation(preset, row, seed, -1, results);
}

double disk_table_val_score(const TablePreset& preset, const Config& config, const std::string& checkpoint,
                            const std::string& out_dir) {
  DND_CHECK(disk_watch_split(config) == "val", preset.path, ": a grid is chosen on the val split, and the data of ",
            checkpoint, " has none (disk.generator.validation_sequences)");
  return evaluate_disk_checkpoint(checkpoint, false, "val", preset.eval_trajectories, out_dir).summary.front().rmse_mean;
}

std::string disk_claim_lines(const TablePreset& preset, const std::vector<DiskTableRow>& rows) {
  return claim_lines<DiskTableRow>(preset, rows, {{"test RMSE, px", &DiskTableRow::test_scores}}, "trajectories");
}

std::vector<DiskTableRow> run_disk_table(const TablePreset& full_preset, const TableOptions& options) {
  const auto part = train_table(full_preset, options);
  const TablePreset& preset = part.preset;
  const auto& rows = part.rows;
  const auto runs = needed_runs(preset, rows);
  for (const auto& r : runs) {
    for (const auto& job : table_run_jobs(preset, r, -1)) {
      plot_training_curves(table_job_folder(preset, job).string(), preset.name + ": run " + job.name());
    }
  }
  std::vector<DiskTableRow> results;
  std::vector<DiskEvaluation> evaluations;
  std::vector<MethodSummary> references, val_references;
  for (const auto& row : rows) {
    DiskTableRow r;
    r.name = row.name;
    r.filter = row.filter;
    r.kind = !row.filter.empty() && filters::disk_filter_is_reference(row.filter) ? "reference" : "filter";
    r.paper = row.paper;
    auto e = read_row_seeds(preset, row, r, val_references);
    const auto config = table_job_config(preset, table_final_job(row.run, preset.run_seeds().front(), -1));
    auto model = filters::make_disk_model(config);
    r.parameters = models::count_parameters(*model);
    r.train_seconds = table_chain_seconds(preset, row.run, -1);
    results.push_back(r);
    if (references.empty()) references.assign(e.summary.begin() + 1, e.summary.end());
    evaluations.push_back(std::move(e));
  }
  // Dead reckoning; and the truth where the target is visible with dead reckoning through occlusions.
  const auto& reference_names = table_reference_row_names(Task::kDisk);
  for (size_t i = 0; i < references.size() && i < reference_names.size(); ++i) {
    DiskTableRow r;
    r.name = reference_names[i];
    r.kind = "reference";
    r.rmse = references[i].rmse_mean;
    r.spread = references[i].spread_mean;
    r.se = references[i].rmse_se;
    r.trajectory_se = references[i].rmse_se;
    if (i < val_references.size()) r.val_rmse = val_references[i].rmse_mean;
    // Neither depends on the seed: the same scores for each, so that claims pair them.
    std::vector<double> scores;
    for (const auto& t : evaluations.front().trajectories)
      scores.push_back(i == 0 ? t.dead_reckoning_rmse : t.reference_rmse);
    r.test_scores.assign(preset.run_seeds().size(), scores);
    results.push_back(r);
  }
  flag_rows_worse_than_sensor(results, [](const DiskTableRow& r) { return r.val_rmse; }, "px (RMSE)");

  const auto note = disk_table_note(preset, results);
  write_table_files(preset.run_dir, disk_table_columns(results), results.size(),
                    {{"table", preset.name},
                     {"preset", preset.path},
                     {"split", "test"},
                     {"seeds", preset.run_seeds()},
                     {"claims", disk_claim_lines(preset, results)},
                     {"grids", table_grid_json(preset, runs, {-1})}},
                    note);
  write_bar_chart(preset, results);
  write_reliability_plot(preset, results, [](const DiskTableRow& r) {
    BeliefScores all = r.belief_visible;
    all.add(r.belief_occluded);
    return all;
  }, "position (visible and occluded frames)");
  write_trajectory_overlays(preset, results, evaluations, kOverlayTrajectories);
  return results;
}

std::string disk_table_markdown(const TablePreset& preset, const std::vector<DiskTableRow>& rows) {
  return table_markdown(disk_table_columns(rows), rows.size(), disk_table_note(preset, rows));
}

}  // namespace dnd::experiments
