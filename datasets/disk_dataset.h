// Reading disk-tracking sequences written by the generator (datasets/disk_generator.h), lazily and in a
// bounded amount of memory, plus the sample construction the filter and its training use.
#pragma once

#include <torch/types.h>

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <mutex>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "src/core/config.h"

namespace dnd::datasets {

// One whole sequence, time-major.
struct DiskTrajectory {
  int64_t index = 0;
  torch::Tensor frames;    // (T, 3, S, S) uint8 RGB
  torch::Tensor position;  // (T, 2) float32, pixels (x = column, y = row)
  torch::Tensor velocity;  // (T, 2) float32, pixels/frame (constant drift)
  torch::Tensor visible;   // (T,) int64, visible target pixels
  torch::Tensor occluded;  // (T,) bool
  int64_t length() const { return position.size(0); }
};

// Opens <dir>/<split>/ and reads sequences on demand. The manifest is checked against the files; a missing
// or corrupt file is an error naming the path and the command that regenerates it.
class DiskSequenceReader {
 public:
  DiskSequenceReader(const std::string& dir, const std::string& split);
  int64_t size() const { return sequences_; }
  int64_t frames() const { return frames_; }
  int64_t image_size() const { return image_size_; }
  const std::string& root() const { return root_; }
  DiskTrajectory load(int64_t index) const;
  // Throws, naming the key and the fix, where the manifest's generator parameters (and image size) differ
  // from `generator`: a model trained or evaluated on data of another task would fail silently.
  void check_generated_by(const DiskGeneratorConfig& generator) const;

 private:
  std::string root_;
  int64_t sequences_ = 0, frames_ = 0, image_size_ = 0;
  std::map<std::string, double> generator_;  // the manifest's generator: section
};

// Streams trajectories in a given order; a background thread decodes up to `prefetch` of them ahead, so
// memory stays bounded by `prefetch` trajectories whatever the dataset size. Errors on the thread are
// rethrown by `next`.
class DiskTrajectoryStream {
 public:
  DiskTrajectoryStream(const DiskSequenceReader& reader, std::vector<int64_t> order, int64_t prefetch);
  ~DiskTrajectoryStream();
  DiskTrajectoryStream(const DiskTrajectoryStream&) = delete;
  DiskTrajectoryStream& operator=(const DiskTrajectoryStream&) = delete;
  // The next trajectory in order, or nullopt at the end.
  std::optional<DiskTrajectory> next();

 private:
  void produce();

  const DiskSequenceReader& reader_;
  std::vector<int64_t> order_;
  size_t prefetch_;
  std::deque<DiskTrajectory> ready_;
  std::mutex mutex_;
  std::condition_variable changed_;
  size_t produced_ = 0;
  bool stop_ = false;
  std::exception_ptr error_;
  std::thread worker_;
};

// One sample of a sequence: the context frames of time t and its labels.
struct DiskSample {
  int64_t sequence = 0, time = 0;
  torch::Tensor frames;    // (C+1, 3, S, S) uint8: frames t - C*spacing .. t, oldest first
  torch::Tensor position;  // (2,) pixels at t
  torch::Tensor velocity;  // (2,) pixels/frame
  bool occluded = false;
};

// Shuffled samples of a split, in bounded memory: the sequences stream in the epoch's shuffled order (decoded
// ahead on DiskTrajectoryStream's thread) into a pool of `pool_trajectories` trajectories; each `next` draws
// a random remaining sample of the pool and refills the pool when a trajectory is used up. Every sample
// (sequence, t >= first_sample_time) of the epoch comes out exactly once; the order is a function of
// (seed, epoch) only.
class DiskSampleStream {
 public:
  DiskSampleStream(const DiskSequenceReader& reader, const DiskDataConfig& config, uint64_t seed, int64_t epoch,
                   int64_t pool_trajectories);
  std::optional<DiskSample> next();  // nullopt at the end of the epoch

 private:
  struct Pooled {
    DiskTrajectory trajectory;
    std::vector<int64_t> times;  // sample times not yet served
  };
  void refill();

  DiskDataConfig config_;
  DiskTrajectoryStream stream_;
  std::vector<Pooled> pool_;
  size_t pool_size_;
  std::mt19937_64 rng_;
};

// The order of sequence indices for an epoch: 0..n-1 shuffled by (seed, epoch), or in order when !shuffle.
std::vector<int64_t> epoch_order(int64_t n, uint64_t seed, int64_t epoch, bool shuffle);

// Sample times of a sequence of `length` frames: t = first_sample_time .. length-1 with
// first_sample_time = context_frames * frame_spacing (reference: 6 .. 99).
int64_t first_sample_time(const DiskDataConfig& config);
// Frame indices of the sample at time t, oldest first: t - context_frames*spacing, ..., t - spacing, t.
std::vector<int64_t> context_indices(const DiskDataConfig& config, int64_t t);

// uint8 RGB (..., 3, H, W) -> float, normalised per channel: (x / 255 - mean) / std.
torch::Tensor normalize_images(const torch::Tensor& images, const DiskDataConfig& config);

}  // namespace dnd::datasets
