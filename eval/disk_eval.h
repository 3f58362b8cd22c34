// Evaluation of the disk-tracking filter (docs/design.md §6): per test trajectory the RMSE over frames
// t0..T-1 and both coordinates (pixels), reported as the mean over trajectories with the paper's "+-" (mean
// within-trajectory std of the per-frame error sqrt((ex^2 + ey^2)/2)) and the standard error across
// trajectories. Any disk filter (src/filters/disk_methods.h) is scored; the process model alone (dead
// reckoning x_t = x_t0 + v (t - t0)) and the occlusion reference are evaluated alongside.
#pragma once

#include <nlohmann/json.hpp>

#include <memory>
#include <string>
#include <vector>

#include "datasets/disk_dataset.h"
#include "eval/belief_scores.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/filters/filter.h"

namespace dnd::eval {

struct TrajectoryError {
  int64_t index = 0;
  double rmse = 0, spread = 0;  // filter
  double dead_reckoning_rmse = 0;
  double reference_rmse = 0;  // occlusion_reference
  int64_t occluded_frames = 0;
};

// One filtered frame: time index t (t0..T-1), truth and estimate in pixels, whether the target was occluded.
struct FrameEstimate {
  int64_t trajectory = 0, time = 0;
  float truth_x = 0, truth_y = 0, estimate_x = 0, estimate_y = 0;
  bool occluded = false;
};

struct MethodSummary {
  std::string method;
  double rmse_mean = 0, spread_mean = 0, rmse_se = 0;
};

struct DiskEvaluation {
  std::string checkpoint, weights, split;
  std::vector<std::string> overrides;  // key=value settings applied to the checkpoint's stored config
  int64_t step = 0;
  std::vector<TrajectoryError> trajectories;
  std::vector<FrameEstimate> frames;   // every filtered frame of every trajectory, in order
  std::vector<MethodSummary> summary;  // the filter, dead reckoning, the occlusion reference
  // Filter RMSE pooled over all frames where the target is visible / occluded (a diagnostic, pixels).
  double rmse_visible_frames = 0, rmse_occluded_frames = 0;
  // The filter's stated uncertainty (eval/belief_scores.h) over the visible / occluded frames, where it has
  // a belief (filters::Filter::has_belief; not with disk.eval_prior_from_truth).
  bool has_belief = false;
  BeliefScores belief_visible, belief_occluded;
  double seconds = 0, filter_steps_per_s = 0;
};

// What the occlusions alone cost: the estimate (F, 2) pixels for t = first..T-1 of a filter that is told the
// true position wherever the target is visible and dead-reckons x_{t-1} + v through occlusions (the stage-2
// teacher-forcing prior there). Not a strict bound (a filter may use the few pixels of a partly hidden
// target), but no filter that sees only the frames should expect to be much better on average.
torch::Tensor occlusion_reference(const datasets::DiskTrajectory& trajectory, int64_t first);

// Trajectories per batch in `dnd eval` and the evaluations during training: a filter steps its whole batch
// at once, so a batch of a whole 50-sequence split spends each step's fixed work once (the cpu preset's DnD
// evaluates 1.7x faster than in batches of 10).
constexpr int64_t kDiskEvalBatch = 50;

// Runs `filter` (batches of `batch` trajectories, each started from the truth [x, y, vx, vy] at t0) over
// `max_trajectories` sequences of `split` (0 = all) and scores columns 0-1 of its means at t >= t0, beside
// dead reckoning and the occlusion reference; `label` names the filter's row. A filter with a belief runs
// step by step (the same estimates as `run`, its contract) and its beliefs are scored. With
// config.disk.eval_prior_from_truth the filter (dnd or vint) gets the true positions as its priors. Writes
// plots of the first `plots` trajectories into `out_dir`/plots when out_dir is not empty.
DiskEvaluation evaluate_disk(filters::Filter& filter, const std::string& label, const Config& config,
                             const std::string& split, int64_t max_trajectories, int64_t batch,
                             const std::string& out_dir, int64_t plots);

// The filter `dnd eval` scores for checkpoint `c` at `checkpoint_path` with its (overridden) `config`: filter
// `filter` (empty: the checkpoint's method's), EMA weights unless use_raw, the sampling noise of `split`, and
// DnD's heatmap token table beside the checkpoint where the config asks for it (built if missing or stale).
std::unique_ptr<filters::Filter> make_disk_checkpoint_filter(const std::string& checkpoint_path,
                                                             const Checkpoint& c, const Config& config,
                                                             const std::string& filter, bool use_raw,
                                                             const std::string& split);

// Loads a checkpoint of task disk (EMA weights unless use_raw) and evaluates it; writes eval.json, eval.md,
// trajectories.csv, frames.csv (every estimate) and plots/ into `out_dir` (default: the checkpoint's run
// folder /eval_<split>). `overrides` (key.path=value) change the stored config before the model is built,
// e.g. for inference settings such as diffusion.estimate_samples=8; they are recorded in the report.
// `filter` names the filter to build from it (src/filters/disk_methods.h; empty: the checkpoint's method's).
DiskEvaluation evaluate_disk_checkpoint(const std::string& checkpoint_path, bool use_raw,
                                        const std::string& split, int64_t max_trajectories,
                                        std::string out_dir, const std::vector<std::string>& overrides = {},
                                        const std::string& filter = "");

// A belief's scores as JSON: steps, nll, coverage_1sigma, coverage_2sigma, coverage_levels, coverage.
nlohmann::json belief_json(const BeliefScores& scores);

// The Markdown table of the summary.
std::string disk_evaluation_markdown(const DiskEvaluation& e);

void write_disk_report(const DiskEvaluation& e, const std::string& out_dir);

}  // namespace dnd::eval
