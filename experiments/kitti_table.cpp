#include "experiments/kitti_table.h"

#include <ATen/Parallel.h>
#include <fmt/format.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>

#include "datasets/kitti_dataset.h"
#include "eval/kitti_eval.h"
#include "eval/plots.h"
#include "experiments/table_runs.h"
#include "models/conditional_unet1d.h"
#include "models/kitti_model.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/progress.h"
#include "src/core/rng.h"
#include "src/core/slug.h"
#include "src/filters/registry.h"
#include "train/trainer.h"

namespace dnd::experiments {
namespace {

namespace fs = std::filesystem;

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

}  // namespace

std::vector<KittiTableRow> run_kitti_table(const TablePreset& preset, const TableOptions& options) {
  DND_CHECK(preset.task == "kitti", preset.path, ": not a KITTI table (table.data is of task ", preset.task, ")");
  const auto rows = select_rows(preset, options.rows);
  train_table_jobs(preset, needed_runs(preset, rows), preset.folds, {options.parallel, options.threads, options.quiet});
  for (const auto& r : needed_runs(preset, rows)) {
    for (const int64_t fold : preset.folds) {
      const auto folder = table_run_folder(preset, r, fold).string();
      eval::plot_training_curves(folder, fmt::format("{}: run {}, fold {}", preset.name, r, fold));
    }
  }
  std::vector<KittiTableRow> results;
  KittiTableRow dead{"Dead reckoning (process model alone)"};
  for (const auto& row : rows) {
    KittiTableRow r;
    r.name = row.name;
    r.paper = row.paper;
    r.paper_deg = row.paper_deg;
    double seconds = 0;
    for (const int64_t fold : preset.folds) {
      const auto config = table_run_config(preset, preset.run(row.run), fold);
      r.smoother = config.kitti.method == "smoother" && row.filter.empty();
      const auto checkpoint = train::latest_checkpoint_path(config.train.run_dir);
      const auto dir = fs::path(preset.run_dir) / "rows" / slug(row.name) / fmt::format("fold_{}", fold);
      for (const std::string split : {"val", "test"}) {
        if (split == "val" && config.kitti.data.val_sequences == 0) continue;
        std::fprintf(stderr, "table: evaluating '%s' fold %lld on %s (%s)\n", row.name.c_str(),
                     static_cast<long long>(fold), split.c_str(), checkpoint.c_str());
        const bool sensor = row.filter == "sensor";
        std::vector<eval::LabelledCheckpoint> checkpoints;
        if (!sensor) checkpoints.push_back({row.name, checkpoint, row.eval_overrides});
        const auto result = eval::evaluate_kitti_fold(config, sensor ? checkpoint : "", checkpoints, false,
                                                      (dir / split).string(), split);
        const auto& scored = result.methods.back();
        (split == "test" ? r.m_per_m : r.val_m_per_m).push_back(scored.m_per_m);
        (split == "test" ? r.deg_per_m : r.val_deg_per_m).push_back(scored.deg_per_m);
        if (&row == &rows.front()) {
          (split == "test" ? dead.m_per_m : dead.val_m_per_m).push_back(result.methods.front().m_per_m);
          (split == "test" ? dead.deg_per_m : dead.val_deg_per_m).push_back(result.methods.front().deg_per_m);
        }
      }
      const double s = table_chain_seconds(preset, row.run, fold);
      seconds = (s < 0 || seconds < 0) ? -1 : seconds + s;
      if (fold == preset.folds.front()) {
        const Checkpoint stored = load_checkpoint(checkpoint);
        Config model_config = parse_config(stored.config_yaml, checkpoint + " [config]",
                                           row.eval_overrides);
        model_config.kitti.data = config.kitti.data;
        models::KittiModel model(model_config);
        load_checkpoint_weights(*model, stored, false, checkpoint);
        r.parameters = models::count_parameters(*model);
        const auto filter = filters::make_kitti_filter(row.filter.empty() ? model_config.kitti.method : row.filter,
                                                       model, model_config, derive_seed(config.seed, "bench"));
        r.steps_per_second = steps_per_second(*filter, model_config);
      }
    }
    r.train_seconds = seconds;
    results.push_back(r);
  }
  results.push_back(dead);
  for (auto& r : results) {
    std::tie(r.mean_m_per_m, r.se_m_per_m) = mean_and_se(r.m_per_m);
    std::tie(r.mean_deg_per_m, r.se_deg_per_m) = mean_and_se(r.deg_per_m);
    r.val_mean_m_per_m = mean_and_se(r.val_m_per_m).first;
    r.val_mean_deg_per_m = mean_and_se(r.val_deg_per_m).first;
  }

  const fs::path dir(preset.run_dir);
  fs::create_directories(dir);
  write_file_atomically((dir / "table.md").string(), [&](std::ostream& os) { os << kitti_table_markdown(preset, results); });
  const auto number = [](double v) { return std::isnan(v) ? nlohmann::json() : nlohmann::json(v); };
  nlohmann::json json{{"table", preset.name}, {"preset", preset.path}, {"folds", preset.folds},
                      {"rows", nlohmann::json::array()}};
  for (const auto& r : results) {
    json["rows"].push_back({{"name", r.name},
                            {"smoother", r.smoother},
                            {"m_per_m", number(r.mean_m_per_m)},
                            {"m_per_m_standard_error", number(r.se_m_per_m)},
                            {"deg_per_m", number(r.mean_deg_per_m)},
                            {"deg_per_m_standard_error", number(r.se_deg_per_m)},
                            {"val_m_per_m", number(r.val_mean_m_per_m)},
                            {"val_deg_per_m", number(r.val_mean_deg_per_m)},
                            {"per_fold", {{"m_per_m", r.m_per_m}, {"deg_per_m", r.deg_per_m},
                                          {"val_m_per_m", r.val_m_per_m}, {"val_deg_per_m", r.val_deg_per_m}}},
                            {"parameters", r.parameters},
                            {"steps_per_second_batch_1", r.steps_per_second},
                            {"train_seconds", r.train_seconds},
                            {"paper_m_per_m", r.paper},
                            {"paper_deg_per_m", r.paper_deg}});
  }
  write_file_atomically((dir / "table.json").string(), [&](std::ostream& os) { os << json.dump(2) << "\n"; });
  write_file_atomically((dir / "table.csv").string(), [&](std::ostream& csv) {
    csv << "row,smoother,m_per_m,m_per_m_se,deg_per_m,deg_per_m_se,val_m_per_m,val_deg_per_m,parameters,"
           "steps_per_second,train_seconds,paper_m_per_m,paper_deg_per_m\n";
    for (const auto& r : results) {
      csv << fmt::format("\"{}\",{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{},{:.1f},{:.1f},\"{}\",\"{}\"\n", r.name,
                         r.smoother ? 1 : 0, r.mean_m_per_m, r.se_m_per_m, r.mean_deg_per_m, r.se_deg_per_m,
                         r.val_mean_m_per_m, r.val_mean_deg_per_m, r.parameters, r.steps_per_second, r.train_seconds,
                         r.paper, r.paper_deg);
    }
  });
  write_bar_chart(preset, results);
  return results;
}

std::string kitti_table_markdown(const TablePreset& preset, const std::vector<KittiTableRow>& rows) {
  std::string out =
      "| method | m/m | deg/m | val m/m | val deg/m | parameters | steps/s | training | paper m/m | paper deg/m |\n"
      "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
  const auto val = [](double v) { return std::isnan(v) ? std::string() : fmt::format("{:.4f}", v); };
  for (const auto& r : rows) {
    out += fmt::format("| {}{} | {:.4f} ± {:.4f} | {:.4f} ± {:.4f} | {} | {} | {} | {} | {} | {} | {} |\n", r.name,
                       r.smoother ? " (smoother)" : "", r.mean_m_per_m, r.se_m_per_m, r.mean_deg_per_m, r.se_deg_per_m,
                       val(r.val_mean_m_per_m), val(r.val_mean_deg_per_m),
                       r.parameters > 0 ? std::to_string(r.parameters) : "",
                       r.steps_per_second > 0 ? fmt::format("{:.0f}", r.steps_per_second) : "",
                       r.train_seconds >= 0 ? format_duration(r.train_seconds) : "", r.paper, r.paper_deg);
  }
  return out + fmt::format(
                   "\nMean over the {} test folds ± the standard error over folds; each fold's held-out sequence "
                   "scored once, with windows of kitti.data.eval_window samples from the truth of their first. The "
                   "val columns are the same on each fold's validation sequences, on which every choice was made. "
                   "A smoother sees the whole window. steps/s: one filter step at batch 1 on one thread. "
                   "`dnd table {}`.\n",
                   preset.folds.size(), preset.path);
}

}  // namespace dnd::experiments
