// Evaluation of the KITTI filters (docs/design.md §11, docs/design.md §11).
//
// Each disjoint window of kitti.data.eval_window samples s_0 .. s_T of a held-out trajectory (both cameras,
// plain and mirrored) starts the filter from the ground truth s_0 and runs T steps. The window's errors are
// taken at the final step: translation |(x_T, y_T) - truth| in m and rotation |wrap(theta_T - truth)| in
// deg, each divided by the ground-truth path length d = sum_k |p_{k+1} - p_k| over the T steps. A fold's
// score is the mean over its windows; the cross-validation score is the mean over folds with +- the standard
// error over folds (population std / sqrt(n)).
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "datasets/kitti_dataset.h"
#include "eval/belief_scores.h"
#include "models/kitti_model.h"
#include "src/core/config.h"
#include "src/filters/filter.h"

namespace dnd::eval {

struct KittiWindowError {
  double translation_m = 0, rotation_deg = 0, path_length_m = 0;
  double m_per_m() const { return translation_m / path_length_m; }
  double deg_per_m() const { return rotation_deg / path_length_m; }
};

// estimates (T, 5): the filter's states for samples 1 .. T of a window; truth (T + 1, 5): samples 0 .. T.
KittiWindowError kitti_window_error(const torch::Tensor& estimates, const torch::Tensor& truth);

// Runs `filter` over `windows` of `trajectories`, all windows as one batch (they have equal length).
// Returns per window its error; `estimates` (if not null) receives the (T, windows, 5) states; `belief` (if
// not null, and where filter.has_belief()) gets every step's (v, omega) belief scored against the truth
// (eval/belief_scores.h: the velocities are what every KITTI filter estimates from the images).
std::vector<KittiWindowError> evaluate_kitti_windows(filters::Filter& filter,
                                                     const std::vector<datasets::KittiTrajectory>& trajectories,
                                                     const std::vector<datasets::KittiWindow>& windows,
                                                     torch::Tensor* estimates = nullptr,
                                                     BeliefScores* belief = nullptr);

struct KittiMethodScore {
  std::string method;
  double m_per_m = 0, deg_per_m = 0;
  int64_t windows = 0;
  bool has_belief = false;
  BeliefScores belief{};  // of (v, omega) in m/s and rad/s, over every step of every window
};

// The mean m/m and deg/m over windows.
KittiMethodScore kitti_method_score(const std::string& method, const std::vector<KittiWindowError>& errors);

struct KittiFoldResult {
  int64_t fold = 0;
  std::string test_sequence;  // the evaluated sequences (the held-out one, or the validation ones)
  std::vector<KittiMethodScore> methods;
  double seconds = 0;
};

// A DnD checkpoint to evaluate with its label, e.g. {"DnD (3L, K = 10, after stage 2)", path}.
struct LabelledCheckpoint {
  std::string label{}, path{};
  std::vector<std::string> overrides{};  // key=value evaluation settings applied to the checkpoint's config
  std::string filter{};                  // the filter to build from it (src/filters/kitti_methods.h); empty: its method's
};

// Evaluates on the held-out sequence of fold kitti.data.fold of `config` (split "test"; "val": its
// validation sequences): dead reckoning, the sensor alone (velocity head of `sensor_checkpoint`, skipped when
// empty) and each checkpoint with its filter (default: that of its kitti.method) (EMA weights unless use_raw). Writes `out_dir`/windows.csv (per method and window), result.json, result.md and
// trajectories.{csv,gp,png} (the first window of each method against the truth, in metres; eval/plots.h)
// when out_dir is not empty.
KittiFoldResult evaluate_kitti_fold(const Config& config, const std::string& sensor_checkpoint,
                                    const std::vector<LabelledCheckpoint>& dnd_checkpoints, bool use_raw,
                                    const std::string& out_dir, const std::string& split = "test");

// The stage-0 checkpoint `checkpoint` descends from, followed through train.init_from (itself for a stage-0
// checkpoint): its velocity head is the sensor alone, which later stages retrain for the U-Net and leave
// behind. Empty where the chain has no stage-0 ancestor on disk.
std::string stage0_ancestor(const std::string& checkpoint);

// A KITTI checkpoint on its fold's held-out sequence (split "test") or validation sequences ("val"): dead
// reckoning, the sensor alone (of its stage-0 ancestor) and, from stage 1 on, its method. Reports go to
// `out_dir` (empty = RUN_DIR/eval or RUN_DIR/eval_val); returns the result and that folder. `overrides`
// (key=value) apply to the checkpoint's config, for the fold's evaluation settings and its method's filter
// (e.g. diffusion.estimate_samples=8).
// The model of a KITTI checkpoint (EMA weights unless use_raw), on its config's device; its config (with
// `overrides` applied) into *config_out when given.
models::KittiModel load_kitti_model(const std::string& path, bool use_raw, Config* config_out,
                                    const std::vector<std::string>& overrides = {});

std::pair<KittiFoldResult, std::string> evaluate_kitti_checkpoint(const std::string& checkpoint, bool use_raw,
                                                                  std::string out_dir, const std::string& split = "test",
                                                                  const std::vector<std::string>& overrides = {});

// "DnD (3L, K = 10, after stage 2)": the U-Net size by its levels, K, the stage; a baseline's row name
// ("dEKF", ...) for the other methods.
std::string kitti_dnd_label(const Config& config);

// The Markdown table of one fold.
std::string kitti_fold_markdown(const KittiFoldResult& result);

// A fold's result as the JSON of its result.json, read back exactly (throws naming `origin` when malformed).
nlohmann::json kitti_fold_result_json(const KittiFoldResult& result);
KittiFoldResult kitti_fold_result_from_json(const nlohmann::json& json, const std::string& origin);
// result.json of a fold, written by evaluate_kitti_fold, read back.
KittiFoldResult read_kitti_fold_result(const std::string& path);

struct KittiCrossvalRow {
  std::string method;
  double m_per_m = 0, m_per_m_se = 0, deg_per_m = 0, deg_per_m_se = 0;
  int64_t folds = 0;
};

// Mean over folds and standard error (population std / sqrt(n)) per method, in the order methods first appear.
std::vector<KittiCrossvalRow> aggregate_kitti_folds(const std::vector<KittiFoldResult>& folds);
std::string crossval_markdown(const std::vector<KittiCrossvalRow>& rows,
                              const std::vector<KittiFoldResult>& folds);
std::string crossval_json(const std::vector<KittiCrossvalRow>& rows, const std::vector<KittiFoldResult>& folds);
// Per-fold m/m and deg/m of every method as grouped bars: `dir`/crossval.{csv,gp,png}.
void write_crossval_plot(const std::vector<KittiFoldResult>& folds, const std::string& dir);

}  // namespace dnd::eval
