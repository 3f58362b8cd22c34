// KITTI odometry sequences as trajectories for the DnD filter (docs/design.md §8;
// the folds and windows of §11).
//
// Reading: the raw odometry layout (`sequences/NN/image_{2,3}/%06d.png`, optional `sequences/NN/times.txt`,
// `poses/NN.txt`) or, with layout "dpf", the 50x150 layout of the differentiable-filter papers
// (`NN/image_{2,3}/<prefix>_%07d.png`, `NN_image1.txt`). Every inconsistency is an error naming the file and
// the fix: counts that disagree, gaps in frame names, malformed or non-finite pose lines, fewer than 3
// frames, mixed image sizes.
//
// Preprocessing of one sequence and camera: decode RGB, resize to image_height x image_width (filter from
// the config), state from the poses (x = tz, y = -tx, theta = atan2(r31, r33) = atan2(p[8], p[10]), wrapped),
// forward-difference velocities divided by dt, alignment to L = N - 2 samples (sample j: frame j+1,
// difference frame j+1 - frame j, pose of frame j+1, motion j+1 -> j+2), and optionally the left-right
// mirrored copy (images flipped along the width, y, theta, omega negated).
//
// With kitti.data.cache_dir set, the decoded and resized frames of each sequence and camera are cached there
// (one file per sequence and camera, named by a hash of the size, the filter and every image file's path,
// size and modification time: any change makes a new entry).
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <string>
#include <vector>

#include "src/core/config.h"

namespace dnd::datasets {

// State layout of every KITTI tensor: (x, y, theta, v, omega) in m, m, rad, m/s, rad/s.
constexpr int64_t kKittiStateDim = 5;

// wrap(a) into [-pi, pi).
torch::Tensor wrap_angle(const torch::Tensor& a);
double wrap_angle(double a);

// Poses (N, 12) float64, rows of a row-major 3x4 [R|t] -> states (N - 1, 5) float64: x, y, theta of frame i
// and the motion i -> i+1 (v = |p_{i+1} - p_i| / dt, omega = wrap(theta_{i+1} - theta_i) / dt).
torch::Tensor poses_to_states(const torch::Tensor& poses, double dt);

// One camera's aligned (and possibly mirrored) sequence.
struct KittiTrajectory {
  std::string sequence;  // "00".."10"
  int64_t camera = 2;    // 2 (left) or 3 (right)
  bool mirrored = false;
  torch::Tensor
      frames;  // (L + 1, 3, H, W) uint8 RGB: frames[j + 1] is sample j's image, frames[j] the previous
  torch::Tensor state;  // (L, 5) float32 (see kKittiStateDim)
  int64_t length() const { return state.size(0); }
  // Network input of samples [begin, end): (end - begin, 6, H, W) float32, [R, G, B, dR, dG, dB] in 0..255
  // and -255..255 (not normalised; see KittiStats).
  torch::Tensor observations(int64_t begin, int64_t end) const;
  std::string name() const;  // e.g. "05/image_3/mirrored"
};

// The left-right mirror of a trajectory (docs/design.md §8).
KittiTrajectory mirror(const KittiTrajectory& trajectory);

// Finds and validates the sequences under kitti.data.dir; loads them on request.
class KittiReader {
 public:
  explicit KittiReader(const KittiDataConfig& config);
  // Sequence ids present (with images of both cameras and poses), sorted: "00", "01", ...
  const std::vector<std::string>& sequences() const { return sequences_; }
  // Frames N of a sequence (after validation).
  int64_t frames(const std::string& sequence) const;
  // Decodes, resizes and aligns one camera of one sequence (camera 2 or 3), mirrored on request.
  KittiTrajectory load(const std::string& sequence, int64_t camera, bool mirrored) const;
  // All trajectories of the given sequences: each sequence x {2, 3 if both_cameras} x {plain, mirrored if
  // mirror}, in that order.
  std::vector<KittiTrajectory> load_all(const std::vector<std::string>& sequences) const;

 private:
  // What construction found for one sequence: the image files of each camera in frame order and the poses.
  struct SequenceFiles {
    std::string id;
    std::vector<std::string> images_2, images_3;  // N paths each (images_3 empty without that folder)
    std::string pose_file;
    torch::Tensor poses;  // (N, 12) float64
  };
  const SequenceFiles& files(const std::string& sequence) const;
  // Frames 0..N-2 of one camera, decoded and resized: (N - 1, 3, H, W) uint8 (from the cache if enabled).
  torch::Tensor load_frames(const SequenceFiles& files, int64_t camera) const;

  KittiDataConfig config_;
  std::vector<std::string> sequences_;
  std::vector<SequenceFiles> files_;  // parallel to sequences_
};

// Fold k of a scheme: "kitti10" (00, 02..10; fold k holds out the k-th; 01 never used) or "kitti11" (00..10).
// The `val_sequences` sequences after the test one in that list (cyclically) are the fold's validation set,
// the rest its training set.
struct KittiFold {
  int64_t index = 0;
  std::vector<std::string> train, val;
  std::string test;
};
KittiFold kitti_fold(const std::string& scheme, int64_t index, int64_t val_sequences = 0);
int64_t kitti_fold_count(const std::string& scheme);

// A window of a trajectory: samples [start, start + length).
struct KittiWindow {
  int64_t trajectory = 0;  // index into the trajectory list it was made from
  int64_t start = 0;
  int64_t length = 0;
};
// Overlapping training windows: starts 0, stride, ... while start + length <= L, for every trajectory.
std::vector<KittiWindow> training_windows(const std::vector<KittiTrajectory>& trajectories, int64_t length,
                                          int64_t stride);
// Disjoint evaluation windows: starts 0, length, 2 length, ... (floor(L / length) per trajectory).
std::vector<KittiWindow> disjoint_windows(const std::vector<KittiTrajectory>& trajectories, int64_t length);

// Normalisation statistics, computed on the training trajectories only and stored with the model, which
// applies them (models::KittiModelImpl::set_statistics, normalize_observations, normalize_state).
struct KittiStats {
  std::vector<double> image_mean, image_std;  // 3 each (R, G, B), 0..255 units
  std::vector<double> diff_mean, diff_std;    // 3 each
  std::vector<double> state_mean, state_std;  // 5 each
  // As a flat float64 tensor of 22 values (for checkpoints) and back.
  torch::Tensor to_tensor() const;
  static KittiStats from_tensor(const torch::Tensor& t);
};
// theta's statistics are fixed to mean 0, std 1 (an angle is not shifted); the others are population
// mean and std over all samples (std floored at 1e-6).
KittiStats compute_kitti_stats(const std::vector<KittiTrajectory>& trajectories);

// Whether `name` is a sequence id of the layouts: two digits ("00" .. "99").
bool is_kitti_sequence_id(const std::string& name);

// Writes one sequence in the raw layout under `root` (used by the synthetic generator and the tests):
// sequences/<id>/image_2/%06d.png, image_3/%06d.png, times.txt (%e), poses/<id>.txt (12 columns, %e).
// images_2, images_3: (N, 3, H, W) uint8 RGB; poses (N, 12) float64; times (N) float64.
void write_kitti_sequence(const std::string& root, const std::string& id, const torch::Tensor& images_2,
                          const torch::Tensor& images_3, const torch::Tensor& poses,
                          const torch::Tensor& times);

}  // namespace dnd::datasets
