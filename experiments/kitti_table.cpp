#include "experiments/kitti_table.h"

#include <ATen/Parallel.h>
#include <fmt/format.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>

#include "datasets/kitti_dataset.h"
#include "eval/kitti_eval.h"
#include "eval/plots.h"
#include "experiments/table_runs.h"
#include "experiments/table_checks.h"
#include "experiments/table_writer.h"
#include "models/conditional_unet1d.h"
#include "models/kitti_model.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/progress.h"
#include "src/core/rng.h"
#include "src/filters/kitti_methods.h"
#include "train/trainer.h"

namespace dnd::experiments {
namespace {


// Mean and standard error (population std / sqrt(n)) of per-fold values.
std::pair<double, double> mean_and_se(const std::vector<double>& values) {
  if (values.empty()) return {std::nan(""), std::nan("")};
  double mean = 0, var = 0;
  for (const double v : values) mean += v;
  mean /= static_cast<double>(values.size());
  for (const double v : values) var += (v - mean) * (v - mean);
  var /= static_cast<double>(values.size());
  return {mean, std::sqrt(var / static_cast<double>(values.size()))};
}

// Steps per second of `filter` at batch 1 and one intra-op thread over the first test window of the fold
// (after 3 warm-up steps).
double steps_per_second(filters::Filter& filter, const Config& config) {
  const auto fold = datasets::kitti_fold(config.kitti.data.folds, config.kitti.data.fold,
                                         config.kitti.data.val_sequences);
  const datasets::KittiReader reader(config.kitti.data);
  const auto trajectory = reader.load(fold.test, 2, false);
  const int64_t steps = std::min<int64_t>(trajectory.length() - 1, 30);
  if (steps < 5) return 0;
  const int64_t threads = at::get_num_threads();
  at::set_num_threads(1);
  const auto observations = trajectory.observations(1, steps + 1);
  filter.reset(trajectory.state.slice(0, 0, 1));
  for (int64_t t = 0; t < 3; ++t) filter.step(observations.slice(0, t, t + 1));
  const auto t0 = std::chrono::steady_clock::now();
  for (int64_t t = 3; t < steps; ++t) filter.step(observations.slice(0, t, t + 1));
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  at::set_num_threads(threads);
  return static_cast<double>(steps - 3) / seconds;
}

void write_bar_chart(const TablePreset& preset, const std::vector<KittiTableRow>& rows) {
  std::vector<std::string> names;
  eval::BarPanel translation{"m/m", {{}, {}}, {{}, {}}}, rotation{"deg/m", {{}, {}}, {{}, {}}};
  const auto paper = [](const std::string& text) { return text.empty() ? std::nan("") : std::strtod(text.c_str(), nullptr); };
  for (const auto& r : rows) {
    names.push_back(r.name);
    translation.values[0].push_back(r.mean_m_per_m);
    translation.errors[0].push_back(2 * r.se_m_per_m);
    translation.values[1].push_back(paper(r.paper));
    translation.errors[1].push_back(std::nan(""));
    rotation.values[0].push_back(r.mean_deg_per_m);
    rotation.errors[0].push_back(2 * r.se_deg_per_m);
    rotation.values[1].push_back(paper(r.paper_deg));
    rotation.errors[1].push_back(std::nan(""));
  }
  eval::plot_grouped_bars(preset.run_dir, "table_bars",
                          preset.name + " (test folds): mean over folds, error bars 2 standard errors", names,
                          {"this run", "paper (real KITTI)"}, {translation, rotation});
}

// Every column of the table, once: table.md, table.json and table.csv are written from this list.
std::vector<TableColumn> kitti_table_columns(const std::vector<KittiTableRow>& rows) {
  const auto row = [&rows](size_t r) -> const KittiTableRow& { return rows[r]; };
  const auto mean_se = [](double mean, double se) {
    return TableCell{mean, std::isnan(mean) ? "" : fmt::format("{:.4f} ± {:.4f}", mean, se)};
  };
  return {
      {"method", "name", [=](size_t r) { return text_cell(row(r).name + (row(r).warning.empty() ? "" : " ⚠")); }},
      {"kind", "kind", [=](size_t r) { return text_cell(row(r).kind); }},
      {"m/m", "m_per_m", [=](size_t r) { return mean_se(row(r).mean_m_per_m, row(r).se_m_per_m); }},
      {"", "m_per_m_standard_error", [=](size_t r) { return number_cell(row(r).se_m_per_m, "{}"); }},
      {"deg/m", "deg_per_m", [=](size_t r) { return mean_se(row(r).mean_deg_per_m, row(r).se_deg_per_m); }},
      {"", "deg_per_m_standard_error", [=](size_t r) { return number_cell(row(r).se_deg_per_m, "{}"); }},
      {"", "m_per_m_seed_standard_error", [=](size_t r) { return number_cell(row(r).seed_se_m_per_m, "{}"); }},
      {"", "deg_per_m_seed_standard_error", [=](size_t r) { return number_cell(row(r).seed_se_deg_per_m, "{}"); }},
      {"val m/m", "val_m_per_m", [=](size_t r) { return number_cell(row(r).val_mean_m_per_m, "{:.4f}"); }},
      {"val deg/m", "val_deg_per_m", [=](size_t r) { return number_cell(row(r).val_mean_deg_per_m, "{:.4f}"); }},
      {"", "per_fold",
       [=](size_t r) {
         const auto& x = row(r);
         return TableCell{{{"m_per_m", x.m_per_m}, {"deg_per_m", x.deg_per_m}, {"val_m_per_m", x.val_m_per_m},
                           {"val_deg_per_m", x.val_deg_per_m}},
                          ""};
       },
       false},
      {"(v, ω) NLL", "belief_nll_v_omega",
       [=](size_t r) { return number_cell(row(r).belief.nll(), "{:.2f}", !row(r).has_belief); }},
      {"1σ", "belief_coverage_1sigma_v_omega",
       [=](size_t r) { return number_cell(100 * row(r).belief.coverage_1sigma(), "{:.0f} %", !row(r).has_belief); }},
      {"2σ", "belief_coverage_2sigma_v_omega",
       [=](size_t r) { return number_cell(100 * row(r).belief.coverage_2sigma(), "{:.0f} %", !row(r).has_belief); }},
      {"parameters", "parameters", [=](size_t r) { return count_cell(row(r).parameters, row(r).parameters <= 0); }},
      {"steps/s", "steps_per_second_batch_1",
       [=](size_t r) { return number_cell(row(r).steps_per_second, "{:.0f}", row(r).steps_per_second <= 0); }},
      {"training", "train_seconds", [=](size_t r) { return duration_cell(row(r).train_seconds); }},
      {"paper m/m", "paper_m_per_m", [=](size_t r) { return text_cell(row(r).paper); }},
      {"paper deg/m", "paper_deg_per_m", [=](size_t r) { return text_cell(row(r).paper_deg); }},
      {"", "warning", [=](size_t r) { return text_cell(row(r).warning); }},
  };
}

std::string kitti_table_note(const TablePreset& preset, const std::vector<KittiTableRow>& rows) {
  std::string note = fmt::format(
      "{}. Mean over {} seed(s) and the {} test folds ± the standard error over folds; each fold's held-out sequence "
      "scored once per seed, with windows of kitti.data.eval_window samples from the truth of their first. The val "
      "columns are the same on each fold's validation sequences, on which every choice of that fold was made. A "
      "smoother sees the whole window; a reference row is no learned filter. steps/s: one filter step at batch 1 "
      "on one thread. The belief columns score the Gaussian of each step's (v, ω) belief against the truth on the "
      "test folds: its negative log-likelihood and the coverage of its 1σ and 2σ regions (ideal 39 % / 86 %; DnD: "
      "{} reverse-diffusion samples per step; eval/belief_scores.h); a row without a belief has none. "
      "`dnd table {}`.\n",
      preset.name, preset.run_seeds().size(), preset.folds.size(), preset.belief_samples, preset.path);
  const auto claims = claim_lines<KittiTableRow>(
      preset, rows, {{"m/m", &KittiTableRow::test_m_scores}, {"deg/m", &KittiTableRow::test_deg_scores}}, "folds");
  if (!claims.empty()) note += "\n## Claimed orderings: paired differences (per seed and test fold)\n\n" + claims;
  return note + suspect_rows_markdown(rows) +
         table_grid_markdown(preset, needed_runs(preset, produced_row_specs(preset, rows)), preset.folds,
                             final_val_scores(preset, rows, [](const KittiTableRow& r) { return r.val_m_per_m; }));
}

}  // namespace

double kitti_table_val_score(const TablePreset& preset, const Config& config, const std::string& checkpoint,
                             const std::string& out_dir) {
  DND_CHECK(config.kitti.data.val_sequences > 0, preset.path, ": a grid is chosen on each fold's validation "
            "sequences, and kitti.data.val_sequences is 0");
  // A stage-0 run trains the sensor alone: its grid is scored as the sensor, not as an untrained filter.
  const std::string filter = config.train.stage == 0 ? "sensor" : "";
  return eval::evaluate_kitti_fold(config, "", {{"grid point", checkpoint, {}, filter}}, false, out_dir, "val")
      .methods.back()
      .m_per_m;
}

void evaluate_kitti_table_row(const TablePreset& preset, const TableRowSpec& row, int64_t seed, int64_t fold) {
  const auto config = table_job_config(preset, table_final_job(row.run, seed, fold));
  const auto checkpoint = train::latest_checkpoint_path(config.train.run_dir);
  const auto dir = table_row_folder(preset, row, seed, fold);
  nlohmann::json results;
  for (const std::string split : {"val", "test"}) {
    if (split == "val" && config.kitti.data.val_sequences == 0) continue;
    std::fprintf(stderr, "table: evaluating '%s' fold %lld on %s (%s)\n", row.name.c_str(),
                 static_cast<long long>(fold), split.c_str(), checkpoint.c_str());
    auto overrides = row.eval_overrides;
    if (split == "test" && preset.belief_samples > 0)
      overrides.push_back("diffusion.belief_samples=" + std::to_string(preset.belief_samples));
    results[split] = eval::kitti_fold_result_json(eval::evaluate_kitti_fold(
        config, "", {{row.name, checkpoint, overrides, row.filter}}, false, (dir / split).string(), split));
  }
  if (fold == preset.folds.front() && seed == preset.run_seeds().front()) {
    const Checkpoint stored = load_checkpoint(checkpoint);
    Config model_config = parse_config(stored.config_yaml, checkpoint + " [config]", row.eval_overrides);
    model_config.kitti.data = config.kitti.data;
    auto model = filters::make_kitti_model(model_config);
    load_checkpoint_weights(*model, stored, false, checkpoint);
    const auto filter = filters::make_kitti_filter(row.filter.empty() ? name_of(model_config.kitti.method) : row.filter,
                                                   model, model_config, derive_seed(config.seed, "bench"));
    results["model"] = {{"parameters", models::count_parameters(*model)},
                        {"steps_per_second", steps_per_second(*filter, model_config)},
                        {"smoother", filter->is_smoother()}};
  }
  record_row_evaluation(preset, row, seed, fold, results);
}

std::vector<KittiTableRow> run_kitti_table(const TablePreset& full_preset, const TableOptions& options) {
  const auto part = train_table(full_preset, options);
  const TablePreset& preset = part.preset;
  const auto& rows = part.rows;
  const auto runs = needed_runs(preset, rows);
  for (const auto& r : runs) {
    for (const int64_t fold : preset.folds) {
      for (const auto& job : table_run_jobs(preset, r, fold)) {
        eval::plot_training_curves(table_job_folder(preset, job).string(),
                                   fmt::format("{}: run {}", preset.name, job.name()));
      }
    }
  }
  const auto seeds = preset.run_seeds();
  std::vector<KittiTableRow> results;
  KittiTableRow dead;
  dead.name = table_reference_row_names(Task::kKitti).front();
  dead.kind = "reference";
  for (const auto& row : rows) {
    KittiTableRow r;
    r.name = row.name;
    r.filter = row.filter;
    if (!row.filter.empty() && filters::kitti_filter_is_reference(row.filter)) r.kind = "reference";
    r.paper = row.paper;
    r.paper_deg = row.paper_deg;
    double seconds = 0;
    const size_t folds = preset.folds.size();
    r.m_per_m.assign(folds, 0.0);
    r.deg_per_m.assign(folds, 0.0);
    std::vector<double> val_m(folds, 0.0), val_deg(folds, 0.0);
    bool has_val = false;
    for (const int64_t seed : seeds) {
      r.test_m_scores.emplace_back();
      r.test_deg_scores.emplace_back();
      for (size_t k = 0; k < folds; ++k) {
        const int64_t fold = preset.folds[k];
        const auto recorded = recorded_row_evaluation(preset, row, seed, fold);
        DND_CHECK(recorded, "table: row '", row.name, "' seed ", seed, " fold ", fold, " has no recorded evaluation (",
                  table_row_folder(preset, row, seed, fold).string(), ")");
        const auto where = (table_row_folder(preset, row, seed, fold) / "table_evaluation.json").string();
        for (const std::string split : {"val", "test"}) {
          if (!recorded->contains(split)) continue;
          const auto result = eval::kitti_fold_result_from_json(recorded->at(split), where);
          DND_CHECK(!result.methods.empty(), where, ": the ", split, " result has no method");
          const auto& scored = result.methods.back();
          const double share = 1.0 / static_cast<double>(seeds.size());
          if (split == "test") {
            r.m_per_m[k] += share * scored.m_per_m;
            r.deg_per_m[k] += share * scored.deg_per_m;
            r.test_m_scores.back().push_back(scored.m_per_m);
            r.test_deg_scores.back().push_back(scored.deg_per_m);
            r.has_belief = scored.has_belief;
            r.belief.add(scored.belief);
          } else {
            has_val = true;
            val_m[k] += share * scored.m_per_m;
            val_deg[k] += share * scored.deg_per_m;
          }
          if (&row == &rows.front() && seed == seeds.front()) {
            (split == "test" ? dead.m_per_m : dead.val_m_per_m).push_back(result.methods.front().m_per_m);
            (split == "test" ? dead.deg_per_m : dead.val_deg_per_m).push_back(result.methods.front().deg_per_m);
          }
        }
        if (recorded->contains("model")) {
          const auto& model = recorded->at("model");
          r.parameters = model.at("parameters").get<int64_t>();
          r.steps_per_second = model.at("steps_per_second").get<double>();
          if (model.at("smoother").get<bool>()) r.kind = "smoother";
        }
      }
    }
    if (has_val) {
      r.val_m_per_m = val_m;
      r.val_deg_per_m = val_deg;
    }
    r.seed_se_m_per_m = summarize_seeds(r.test_m_scores).seed_se;
    r.seed_se_deg_per_m = summarize_seeds(r.test_deg_scores).seed_se;
    for (const int64_t fold : preset.folds) {
      const double s = table_chain_seconds(preset, row.run, fold);
      seconds = (s < 0 || seconds < 0) ? -1 : seconds + s;
    }
    r.train_seconds = seconds;
    results.push_back(r);
  }
  // The process model does not depend on the seed: the same scores for each, so that claims pair them.
  dead.test_m_scores.assign(seeds.size(), dead.m_per_m);
  dead.test_deg_scores.assign(seeds.size(), dead.deg_per_m);
  results.push_back(dead);
  for (auto& r : results) {
    std::tie(r.mean_m_per_m, r.se_m_per_m) = mean_and_se(r.m_per_m);
    std::tie(r.mean_deg_per_m, r.se_deg_per_m) = mean_and_se(r.deg_per_m);
    r.val_mean_m_per_m = mean_and_se(r.val_m_per_m).first;
    r.val_mean_deg_per_m = mean_and_se(r.val_deg_per_m).first;
  }
  flag_rows_worse_than_sensor(results, [](const KittiTableRow& r) { return r.val_m_per_m.empty() ? std::nan("") : r.val_mean_m_per_m; }, "m/m");

  write_table_files(preset.run_dir, kitti_table_columns(results), results.size(),
                    {{"table", preset.name},
                     {"preset", preset.path},
                     {"folds", preset.folds},
                     {"seeds", preset.run_seeds()},
                     {"grids", table_grid_json(preset, runs, preset.folds)}},
                    kitti_table_note(preset, results));
  write_bar_chart(preset, results);
  write_reliability_plot(preset, results, [](const KittiTableRow& r) { return r.belief; }, "(v, ω)");
  return results;
}

std::string kitti_table_markdown(const TablePreset& preset, const std::vector<KittiTableRow>& rows) {
  return table_markdown(kitti_table_columns(rows), rows.size(), kitti_table_note(preset, rows));
}

}  // namespace dnd::experiments
