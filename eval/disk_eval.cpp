#include "eval/disk_eval.h"

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <torch/torch.h>
#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "datasets/disk_dataset.h"
#include "eval/plots.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/rng.h"
#include "src/filters/dead_reckoning.h"
#include "src/filters/disk_dnd_filter.h"
#include "src/filters/disk_methods.h"
#include "src/filters/process_models.h"

namespace dnd::eval {
namespace {

namespace fs = std::filesystem;

// Per-frame errors e (F, 2) -> {rmse over frames and coordinates, std over frames of sqrt((ex^2 + ey^2)/2)}.
std::pair<double, double> rmse_and_spread(const torch::Tensor& e) {
  const auto per_frame = (e.pow(2).sum(1) / 2).sqrt();
  return {e.pow(2).mean().sqrt().item<double>(),
          per_frame.numel() > 1 ? per_frame.std().item<double>() : 0.0};
}

MethodSummary summarize(const std::string& name, const std::vector<double>& rmse,
                        const std::vector<double>& spread) {
  const auto r = torch::tensor(rmse, torch::kFloat64);
  MethodSummary s{name, r.mean().item<double>(), 0, 0};
  if (!spread.empty()) s.spread_mean = torch::tensor(spread, torch::kFloat64).mean().item<double>();
  if (rmse.size() > 1) s.rmse_se = r.std().item<double>() / std::sqrt(static_cast<double>(rmse.size()));
  return s;
}

std::vector<double> column(const torch::Tensor& positions, int64_t axis) {
  const auto c = positions.select(1, axis).to(torch::kCPU, torch::kFloat64).contiguous();
  return {c.data_ptr<double>(), c.data_ptr<double>() + c.numel()};
}

// The filter and dead reckoning against the truth over frames first..T-1 of one trajectory.
void plot_trajectory(const datasets::DiskTrajectory& t, const std::string& label,
                     const torch::Tensor& estimate, const torch::Tensor& dead, int64_t first,
                     const std::string& dir) {
  DiskTrackPlot plot;
  plot.title = fmt::format("trajectory {}: {} and dead reckoning", t.index, label);
  const auto truth = t.position.slice(0, first);
  const auto occluded = t.occluded.slice(0, first).to(torch::kBool);
  for (int64_t i = 0; i < truth.size(0); ++i) {
    plot.time.push_back(first + i);
    plot.occluded.push_back(occluded[i].item<bool>());
  }
  plot.truth_x = column(truth, 0);
  plot.truth_y = column(truth, 1);
  plot.methods.push_back({label, column(estimate, 0), column(estimate, 1)});
  plot.methods.push_back({"dead reckoning", column(dead, 0), column(dead, 1)});
  plot_disk_track(dir, fmt::format("trajectory_{:03d}", t.index), plot);
}

// Whether the target is occluded, (T, B) bool, for a batch of trajectories.
torch::Tensor occluded_tb(const std::vector<datasets::DiskTrajectory>& group) {
  std::vector<torch::Tensor> occluded;
  for (const auto& t : group) occluded.push_back(t.occluded.to(torch::kBool));
  return torch::stack(occluded, 1);
}

// `filter` stepped over frames (T, B, ...) from initial (B, S): its means (T, B, D); the Gaussians of its
// beliefs at t >= first scored against the truth (T, B, 2), split by occlusion (T, B) into e's scores.
torch::Tensor run_scoring_beliefs(filters::Filter& filter, const torch::Tensor& frames,
                                  const torch::Tensor& initial, const torch::Tensor& truth,
                                  const torch::Tensor& occluded, int64_t first, DiskEvaluation& e) {
  filter.reset(initial);
  std::vector<torch::Tensor> means;
  for (int64_t t = 0; t < frames.size(0); ++t) {
    const auto belief = filter.step(frames[t]);
    means.push_back(belief.mean);
    if (t < first) continue;
    const auto [mean, covariance] = belief_gaussian(belief, 0, filter.name());  // the position (x, y)
    const auto occ = occluded[t].to(mean.device());
    for (const bool hidden : {false, true}) {
      const auto rows = (hidden ? occ : occ.logical_not()).nonzero().view(-1);
      score_gaussian_beliefs(mean.index_select(0, rows), covariance.index_select(0, rows),
                             truth[t].to(mean.device()).index_select(0, rows),
                             hidden ? e.belief_occluded : e.belief_visible);
    }
  }
  return torch::stack(means, 0);
}

}  // namespace

torch::Tensor occlusion_reference(const datasets::DiskTrajectory& trajectory, int64_t first) {
  const auto truth = trajectory.position.slice(0, first);
  const auto occluded = trajectory.occluded.slice(0, first);
  return torch::where(
      occluded.unsqueeze(1),
      filters::ConstantVelocity::through_occlusions(truth, trajectory.velocity[first], occluded), truth);
}

DiskEvaluation evaluate_disk(filters::Filter& filter, const std::string& label, const Config& config,
                             const std::string& split, int64_t max_trajectories, int64_t batch,
                             const std::string& out_dir, int64_t plots) {
  const auto t0 = std::chrono::steady_clock::now();
  const datasets::DiskSequenceReader reader(config.disk.data.dir, split);
  reader.check_generated_by(config.disk.generator);
  const int64_t n = max_trajectories > 0 ? std::min(max_trajectories, reader.size()) : reader.size();
  DND_CHECK(n > 0, "no sequences to evaluate in '", reader.root(), "'");
  const int64_t first = datasets::first_sample_time(config.disk.data);
  DND_CHECK(filter.first_time() == first, "evaluate_disk: filter '", filter.name(), "' starts at ",
            filter.first_time(), ", the data at t0 = ", first);
  filters::DeadReckoning dead_reckoning(std::make_shared<filters::ConstantVelocity>(), first, true);
  auto* with_priors = dynamic_cast<filters::DiskDndFilter*>(&filter);
  DND_CHECK(!config.disk.eval_prior_from_truth || with_priors,
            "disk.eval_prior_from_truth applies to the dnd and "
            "vint filters, not '",
            filter.name(), "'");
  if (!out_dir.empty() && plots > 0) fs::create_directories(fs::path(out_dir) / "plots");

  DiskEvaluation e;
  e.split = split;
  e.has_belief = filter.has_belief() && !config.disk.eval_prior_from_truth;
  std::vector<double> rmse, spread, dead_rmse, dead_spread, reference_rmse, reference_spread;
  int64_t filter_steps = 0, visible_count = 0, occluded_count = 0;
  double visible_sq = 0, occluded_sq = 0;
  double filter_seconds = 0;
  for (int64_t start = 0; start < n; start += batch) {
    std::vector<datasets::DiskTrajectory> group;
    for (int64_t i = start; i < std::min(n, start + batch); ++i) group.push_back(reader.load(i));
    std::vector<torch::Tensor> frames, initial, truth;
    for (const auto& t : group) {
      frames.push_back(t.frames);
      initial.push_back(torch::cat({t.position[first], t.velocity[first]}));
      truth.push_back(t.position);
    }
    const auto f0 = std::chrono::steady_clock::now();
    const auto frames_tb = torch::stack(frames, 1), initial_b = torch::stack(initial, 0);
    const auto truth_tb = torch::stack(truth, 1);  // (T, B, 2)
    torch::Tensor means;                           // (T, B, D)
    if (config.disk.eval_prior_from_truth) {
      means = with_priors->run_with_priors(frames_tb, initial_b, truth_tb);
    } else if (e.has_belief) {
      means = run_scoring_beliefs(filter, frames_tb, initial_b, truth_tb, occluded_tb(group), first, e);
    } else {
      means = filter.run(frames_tb, initial_b);
    }
    const auto estimates = means.slice(0, first).slice(2, 0, 2).cpu();  // (F, B, 2) positions
    filter_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - f0).count();
    filter_steps += estimates.size(0);
    const auto dead_reckoned =
        dead_reckoning.run(frames_tb, initial_b).slice(0, first).slice(2, 0, 2);  // (F, B, 2)
    for (size_t b = 0; b < group.size(); ++b) {
      const auto& t = group[b];
      const auto truth = t.position.slice(0, first);
      const auto dead = dead_reckoned.select(1, static_cast<int64_t>(b));
      const auto est = estimates.select(1, static_cast<int64_t>(b));
      const auto [r, s] = rmse_and_spread(est - truth);
      const auto sq = (est - truth).pow(2).sum(1).to(torch::kFloat64);  // per frame, both coordinates
      const auto occ = t.occluded.slice(0, first);
      occluded_sq += sq.masked_select(occ).sum().item<double>();
      visible_sq += sq.masked_select(occ.logical_not()).sum().item<double>();
      occluded_count += occ.sum().item<int64_t>();
      visible_count += occ.numel() - occ.sum().item<int64_t>();
      const auto [dr, ds] = rmse_and_spread(dead - truth);
      const auto [rr, rs] = rmse_and_spread(occlusion_reference(t, first) - truth);
      e.trajectories.push_back({t.index, r, s, dr, rr, occ.sum().item<int64_t>()});
      const auto truth_a = truth.accessor<float, 2>();
      const auto est_a = est.accessor<float, 2>();
      const auto occ_a = occ.accessor<bool, 1>();
      for (int64_t i = 0; i < truth.size(0); ++i) {
        e.frames.push_back(
            {t.index, first + i, truth_a[i][0], truth_a[i][1], est_a[i][0], est_a[i][1], occ_a[i]});
      }
      reference_rmse.push_back(rr);
      reference_spread.push_back(rs);
      rmse.push_back(r);
      spread.push_back(s);
      dead_rmse.push_back(dr);
      dead_spread.push_back(ds);
      if (!out_dir.empty() && t.index < plots) {
        plot_trajectory(t, label, est, dead, first, (fs::path(out_dir) / "plots").string());
      }
    }
  }
  e.summary = {summarize(label, rmse, spread),
               summarize("process model (dead reckoning)", dead_rmse, dead_spread),
               summarize("reference: the truth where visible, dead reckoning through occlusions",
                         reference_rmse, reference_spread)};
  e.rmse_visible_frames = visible_count ? std::sqrt(visible_sq / (2.0 * visible_count)) : 0.0;
  e.rmse_occluded_frames = occluded_count ? std::sqrt(occluded_sq / (2.0 * occluded_count)) : 0.0;
  e.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  e.filter_steps_per_s =
      filter_seconds > 0 ? static_cast<double>(filter_steps) / filter_seconds : 0;  // batched
  return e;
}

std::string disk_evaluation_markdown(const DiskEvaluation& e) {
  std::string out = fmt::format(
      "| method | RMSE (px) | ± (mean within-trajectory std) | standard error |\n"
      "| --- | --- | --- | --- |\n");
  for (const auto& s : e.summary) {
    out +=
        fmt::format("| {} | {:.3f} | {:.3f} | {:.3f} |\n", s.method, s.rmse_mean, s.spread_mean, s.rmse_se);
  }
  return out +
         fmt::format(
             "\n{} trajectories of split '{}', checkpoint {} (step {}, {} weights). filter RMSE pooled over "
             "frames with the target visible: {:.3f} px, occluded: {:.3f} px.\n",
             e.trajectories.size(), e.split, e.checkpoint, e.step, e.weights, e.rmse_visible_frames,
             e.rmse_occluded_frames) +
         (e.overrides.empty() ? "" : fmt::format("Config overrides: {}.\n", fmt::join(e.overrides, " "))) +
         (!e.has_belief
              ? ""
              : fmt::format(
                    "Belief (eval/belief_scores.h), visible / occluded frames: NLL {:.3f} / {:.3f}, "
                    "1-sigma coverage {:.1f} % / {:.1f} % (ideal 39.3 %), 2-sigma {:.1f} % / "
                    "{:.1f} % (ideal 86.5 %).\n",
                    e.belief_visible.nll(), e.belief_occluded.nll(), 100 * e.belief_visible.coverage_1sigma(),
                    100 * e.belief_occluded.coverage_1sigma(), 100 * e.belief_visible.coverage_2sigma(),
                    100 * e.belief_occluded.coverage_2sigma()));
}

nlohmann::json belief_json(const BeliefScores& s) {
  std::vector<double> coverage;
  for (size_t l = 0; l < kCoverageLevels.size(); ++l) coverage.push_back(s.coverage(l));
  return {{"steps", s.steps},
          {"nll", s.nll()},
          {"coverage_1sigma", s.coverage_1sigma()},
          {"coverage_2sigma", s.coverage_2sigma()},
          {"coverage_levels", kCoverageLevels},
          {"coverage", coverage}};
}

void write_disk_report(const DiskEvaluation& e, const std::string& out_dir) {
  fs::create_directories(out_dir);
  write_text_atomically((fs::path(out_dir) / "eval.md").string(), disk_evaluation_markdown(e));
  std::string csv = "trajectory,rmse,spread,dead_reckoning_rmse,occlusion_reference_rmse,occluded_frames\n";
  for (const auto& t : e.trajectories) {
    csv += fmt::format("{},{:.6f},{:.6f},{:.6f},{:.6f},{}\n", t.index, t.rmse, t.spread,
                       t.dead_reckoning_rmse, t.reference_rmse, t.occluded_frames);
  }
  write_text_atomically((fs::path(out_dir) / "trajectories.csv").string(), csv);
  std::string frames = "trajectory,t,truth_x,truth_y,estimate_x,estimate_y,occluded\n";
  for (const auto& f : e.frames) {
    frames += fmt::format("{},{},{:.4f},{:.4f},{:.4f},{:.4f},{:d}\n", f.trajectory, f.time, f.truth_x,
                          f.truth_y, f.estimate_x, f.estimate_y, static_cast<int>(f.occluded));
  }
  write_text_atomically((fs::path(out_dir) / "frames.csv").string(), frames);
  nlohmann::json json{{"checkpoint", e.checkpoint},
                      {"weights", e.weights},
                      {"split", e.split},
                      {"step", e.step},
                      {"trajectories", e.trajectories.size()},
                      {"seconds", e.seconds},
                      {"rmse_visible_frames", e.rmse_visible_frames},
                      {"rmse_occluded_frames", e.rmse_occluded_frames},
                      {"overrides", e.overrides},
                      {"methods", nlohmann::json::array()}};
  if (e.has_belief) {
    json["belief"] = {{"visible", belief_json(e.belief_visible)},
                      {"occluded", belief_json(e.belief_occluded)}};
  }
  for (const auto& m : e.summary) {
    json["methods"].push_back(
        {{"method", m.method}, {"rmse", m.rmse_mean}, {"spread", m.spread_mean}, {"rmse_se", m.rmse_se}});
  }
  write_text_atomically((fs::path(out_dir) / "eval.json").string(), json.dump(2) + "\n");
}

std::unique_ptr<filters::Filter> make_disk_checkpoint_filter(const std::string& checkpoint_path,
                                                             const Checkpoint& c, const Config& config,
                                                             const std::string& filter_name, bool use_raw,
                                                             const std::string& split) {
  require_task(config, Task::kDisk, checkpoint_path);
  seed_torch(config.seed);
  std::unique_ptr<filters::Filter> filter;
  try {
    filter = filters::make_disk_filter(filter_name.empty() ? name_of(config.disk.method) : filter_name,
                                       config, &c, use_raw, derive_seed(config.seed, "eval/" + split));
  } catch (const Error& error) {
    throw Error(checkpoint_path + ": " + error.what());
  }
  auto* dnd = dynamic_cast<filters::DiskDndFilter*>(filter.get());
  if (config.disk.heatmap_token_table && dnd && config.disk.use_prediction) {
    const auto path = filters::HeatmapTokenTable::path_beside(checkpoint_path);
    bool rebuilt = false;
    auto table = filters::HeatmapTokenTable::load_or_build(dnd->model(), config, path, &rebuilt);
    std::fprintf(stderr, "heatmap tokens: %lld images, %.1f MB, %s %s\n",
                 static_cast<long long>(table.images()), table.bytes() / 1e6,
                 rebuilt ? fmt::format("built in {:.1f} s and written to", table.build_seconds()).c_str()
                         : "read from",
                 path.c_str());
    dnd->use_heatmap_table(std::make_shared<filters::HeatmapTokenTable>(std::move(table)));
  }
  return filter;
}

DiskEvaluation evaluate_disk_checkpoint(const std::string& checkpoint_path, bool use_raw,
                                        const std::string& split, int64_t max_trajectories,
                                        std::string out_dir, const std::vector<std::string>& overrides,
                                        const std::string& filter_name) {
  const Checkpoint c = load_checkpoint(checkpoint_path);
  const Config config = parse_config(c.config_yaml, checkpoint_path + " [config]", overrides);
  const auto filter = make_disk_checkpoint_filter(checkpoint_path, c, config, filter_name, use_raw, split);
  if (out_dir.empty())
    out_dir = (fs::path(checkpoint_path).parent_path().parent_path() / ("eval_" + split)).string();
  const auto label =
      filter_name.empty() ? filters::disk_method_label(config) : filters::disk_filter_label(filter_name);
  auto e = evaluate_disk(*filter, label, config, split, max_trajectories, kDiskEvalBatch, out_dir, 4);
  e.checkpoint = checkpoint_path;
  e.weights = use_raw ? "raw" : "ema";
  e.overrides = overrides;
  e.step = c.step;
  write_disk_report(e, out_dir);
  return e;
}

}  // namespace dnd::eval
