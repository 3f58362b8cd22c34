#include "datasets/disk_dataset.h"

#include <fmt/format.h>
#include <torch/torch.h>
#include <yaml-cpp/yaml.h>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <filesystem>
#include <cmath>
#include <fstream>
#include <numeric>
#include <random>
#include <sstream>

#include "datasets/disk_generator.h"
#include "src/core/check.h"
#include "src/core/strict_yaml.h"
#include "src/core/rng.h"

namespace dnd::datasets {
namespace {

namespace fs = std::filesystem;

std::string regenerate_hint(const std::string& root) {
  return fmt::format("regenerate it with `dnd generate-disks CONFIG --overwrite` (folder {})", root);
}

}  // namespace

DiskSequenceReader::DiskSequenceReader(const std::string& dir, const std::string& split)
    : root_((fs::path(dir) / split).string()) {
  const fs::path manifest = fs::path(root_) / "manifest.yaml";
  DND_CHECK(fs::exists(manifest), "no disk dataset at '", root_, "' (", manifest.string(),
            " is missing): generate it with `dnd generate-disks CONFIG` or set disk.data.dir");
  YAML::Node m;
  try {
    m = load_strict_yaml(manifest.string());  // one document, no key twice
    const int64_t version = m["format_version"].as<int64_t>();
    DND_CHECK(version == kDiskFormatVersion, manifest.string(), " has format version ", version,
              ", this build reads ", kDiskFormatVersion, ": ", regenerate_hint(root_));
    sequences_ = m["sequences"].as<int64_t>();
    frames_ = m["frames"].as<int64_t>();
    image_size_ = m["image_size"].as<int64_t>();
    for (const auto& entry : m["generator"]) {
      generator_[entry.first.as<std::string>()] = entry.second.as<double>();
    }
  } catch (const YAML::Exception& e) {
    throw Error(
        fmt::format("{} is unreadable ({}): {}", manifest.string(), e.what(), regenerate_hint(root_)));
  } catch (const ConfigError& e) {
    throw Error(fmt::format("{}: {}", e.what(), regenerate_hint(root_)));
  }
  DND_CHECK(sequences_ >= 0 && frames_ > 0 && image_size_ > 0, manifest.string(), " has impossible counts");
  // A sequence is one PNG strip of frames x image_size pixels in a row: OpenCV's width is an int.
  DND_CHECK(sequences_ <= 100000000 && image_size_ <= 4096 && frames_ <= (int64_t{1} << 30) / image_size_,
            manifest.string(), " has counts no generated set has (", sequences_, " sequences, ", frames_,
            " frames of ", image_size_, " px; a sequence's strip is at most 2^30 px wide): ", regenerate_hint(root_));
}

void DiskSequenceReader::check_generated_by(const DiskGeneratorConfig& g) const {
  auto wanted = manifest_generator_entries(g);
  wanted.emplace_back("image_size", static_cast<double>(g.image_size));
  auto stored = generator_;
  stored["image_size"] = static_cast<double>(image_size_);
  for (const auto& [key, value] : wanted) {
    const auto found = stored.find(key);
    if (found == stored.end()) continue;  // a manifest without the entry says nothing about it
    DND_CHECK(std::abs(found->second - value) <= 1e-9 * std::max(1.0, std::abs(value)), "'", root_,
              "' was generated with disk.generator.", key, " = ", found->second, ", the config says ", value,
              ": ", regenerate_hint(root_), ", or set disk.data.dir to another folder");
  }
}

DiskTrajectory DiskSequenceReader::load(int64_t index) const {
  DND_CHECK(0 <= index && index < sequences_, "sequence ", index, " outside [0, ", sequences_, ") of ",
            root_);
  const fs::path folder = fs::path(root_) / fmt::format("seq_{:05d}", index);
  const fs::path png = folder / "frames.png", csv = folder / "labels.csv";
  const cv::Mat strip = cv::imread(png.string(), cv::IMREAD_COLOR);
  const int s = static_cast<int>(image_size_), t_count = static_cast<int>(frames_);
  DND_CHECK(!strip.empty(), "cannot read '", png.string(),
            "' (missing or corrupt): ", regenerate_hint(root_));
  DND_CHECK(strip.rows == s && strip.cols == s * t_count, "'", png.string(), "' is ", strip.cols, "x",
            strip.rows, ", the manifest says ", s * t_count, "x", s, ": ", regenerate_hint(root_));

  DiskTrajectory out;
  out.index = index;
  // (S, T*S, 3) BGR -> (T, 3, S, S) RGB
  const auto hwc = torch::from_blob(const_cast<uint8_t*>(strip.data), {s, t_count, s, 3}, torch::kUInt8);
  out.frames = hwc.flip(3).permute({1, 3, 0, 2}).contiguous();

  std::ifstream in(csv);
  DND_CHECK(in, "cannot read '", csv.string(), "': ", regenerate_hint(root_));
  std::string line;
  std::getline(in, line);
  DND_CHECK(line == "t,x,y,vx,vy,visible,occluded", "'", csv.string(), "' has an unexpected header '", line,
            "'");
  out.position = torch::empty({frames_, 2});
  out.velocity = torch::empty({frames_, 2});
  out.visible = torch::empty({frames_}, torch::kInt64);
  out.occluded = torch::empty({frames_}, torch::kBool);
  auto pos = out.position.accessor<float, 2>(), vel = out.velocity.accessor<float, 2>();
  auto vis = out.visible.accessor<int64_t, 1>();
  auto occ = out.occluded.accessor<bool, 1>();
  int64_t rows = 0;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    std::stringstream ss(line);
    std::string field;
    std::vector<double> v;
    bool numbers = true;  // every field a whole finite number: no "abc", "", "12.5junk", nan or inf
    while (std::getline(ss, field, ',')) {
      char* end = nullptr;
      const double value = std::strtod(field.c_str(), &end);
      numbers = numbers && !field.empty() && end == field.c_str() + field.size() && std::isfinite(value);
      v.push_back(value);
    }
    if (!line.empty() && line.back() == ',') numbers = false;  // an empty last field
    DND_CHECK(numbers && v.size() == 7 && v[0] == static_cast<double>(rows) && rows < frames_ &&
                  v[5] == std::floor(v[5]) && v[5] >= 0 && (v[6] == 0 || v[6] == 1),
              "'", csv.string(), "' line ", rows + 2, " is malformed: '", line,
              "' (expected t,x,y,vx,vy,visible,occluded: finite numbers, t = ", rows,
              ", visible a pixel count, occluded 0 or 1); ", regenerate_hint(root_));
    pos[rows][0] = static_cast<float>(v[1]);
    pos[rows][1] = static_cast<float>(v[2]);
    vel[rows][0] = static_cast<float>(v[3]);
    vel[rows][1] = static_cast<float>(v[4]);
    vis[rows] = static_cast<int64_t>(v[5]);
    occ[rows] = v[6] != 0;
    ++rows;
  }
  DND_CHECK(rows == frames_, "'", csv.string(), "' has ", rows, " frames, the manifest says ", frames_, ": ",
            regenerate_hint(root_));
  return out;
}

DiskTrajectoryStream::DiskTrajectoryStream(const DiskSequenceReader& reader, std::vector<int64_t> order,
                                           int64_t prefetch)
    : reader_(reader),
      order_(std::move(order)),
      prefetch_(static_cast<size_t>(std::max<int64_t>(1, prefetch))) {
  worker_ = std::thread([this] { produce(); });
}

DiskTrajectoryStream::~DiskTrajectoryStream() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  changed_.notify_all();
  worker_.join();
}

void DiskTrajectoryStream::produce() {
  for (size_t i = 0; i < order_.size(); ++i) {
    {
      std::unique_lock<std::mutex> lock(mutex_);
      changed_.wait(lock, [&] { return stop_ || ready_.size() < prefetch_; });
      if (stop_) return;
    }
    try {
      DiskTrajectory t = reader_.load(order_[i]);
      std::lock_guard<std::mutex> lock(mutex_);
      ready_.push_back(std::move(t));
      ++produced_;
    } catch (...) {
      std::lock_guard<std::mutex> lock(mutex_);
      error_ = std::current_exception();
      changed_.notify_all();
      return;
    }
    changed_.notify_all();
  }
}

std::optional<DiskTrajectory> DiskTrajectoryStream::next() {
  std::unique_lock<std::mutex> lock(mutex_);
  changed_.wait(lock, [&] { return !ready_.empty() || error_ || produced_ == order_.size(); });
  if (!ready_.empty()) {
    DiskTrajectory t = std::move(ready_.front());
    ready_.pop_front();
    lock.unlock();
    changed_.notify_all();
    return t;
  }
  if (error_) std::rethrow_exception(error_);
  return std::nullopt;
}

DiskSampleStream::DiskSampleStream(const DiskSequenceReader& reader, const DiskDataConfig& config, uint64_t seed,
                                   int64_t epoch, int64_t pool_trajectories)
    : config_(config),
      stream_(reader, epoch_order(reader.size(), seed, epoch, true), config.prefetch_trajectories),
      pool_size_(static_cast<size_t>(std::max<int64_t>(1, pool_trajectories))),
      rng_(derive_seed(seed, "sample_order", static_cast<uint64_t>(epoch))) {
  refill();
}

void DiskSampleStream::refill() {
  while (pool_.size() < pool_size_) {
    auto t = stream_.next();
    if (!t) return;
    Pooled p{std::move(*t), {}};
    for (int64_t time = first_sample_time(config_); time < p.trajectory.length(); ++time) p.times.push_back(time);
    if (!p.times.empty()) pool_.push_back(std::move(p));
  }
}

std::optional<DiskSample> DiskSampleStream::next() {
  size_t remaining = 0;
  for (const auto& p : pool_) remaining += p.times.size();
  if (remaining == 0) return std::nullopt;
  // A uniform draw over the pool's remaining samples.
  size_t pick = static_cast<size_t>(rng_() % remaining), slot = 0;
  while (pick >= pool_[slot].times.size()) pick -= pool_[slot++].times.size();
  auto& p = pool_[slot];
  std::swap(p.times[pick], p.times.back());
  const int64_t time = p.times.back();
  p.times.pop_back();
  const auto& t = p.trajectory;
  const auto index = torch::tensor(context_indices(config_, time), torch::kInt64);
  DiskSample sample{t.index, time, t.frames.index_select(0, index), t.position[time].clone(),
                    t.velocity[time].clone(), t.occluded[time].item<bool>()};
  if (p.times.empty()) {
    pool_.erase(pool_.begin() + static_cast<std::ptrdiff_t>(slot));
    refill();
  }
  return sample;
}

std::vector<int64_t> epoch_order(int64_t n, uint64_t seed, int64_t epoch, bool shuffle) {
  std::vector<int64_t> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  if (shuffle) {
    std::mt19937_64 rng(derive_seed(seed, "epoch_order", static_cast<uint64_t>(epoch)));
    for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[rng() % i]);  // Fisher-Yates
  }
  return order;
}

int64_t first_sample_time(const DiskDataConfig& config) {
  return config.context_frames * config.frame_spacing;
}

std::vector<int64_t> context_indices(const DiskDataConfig& config, int64_t t) {
  DND_CHECK(t >= first_sample_time(config), "sample time ", t, " has no full context (first is ",
            first_sample_time(config), ")");
  std::vector<int64_t> out;
  for (int64_t k = config.context_frames; k >= 0; --k) out.push_back(t - k * config.frame_spacing);
  return out;
}

torch::Tensor normalize_images(const torch::Tensor& images, const DiskDataConfig& config) {
  DND_CHECK(images.dim() >= 3 && images.size(-3) == 3, "normalize_images: expected (..., 3, H, W), got ",
            images.sizes());
  std::vector<int64_t> shape(static_cast<size_t>(images.dim()), 1);
  shape[shape.size() - 3] = 3;
  const auto opts = torch::TensorOptions().dtype(torch::kFloat32).device(images.device());
  const auto mean = torch::tensor(config.image_mean, opts.dtype(torch::kFloat64)).to(opts).view(shape);
  const auto std = torch::tensor(config.image_std, opts.dtype(torch::kFloat64)).to(opts).view(shape);
  const auto x =
      images.dtype() == torch::kUInt8 ? images.to(torch::kFloat32) / 255.0 : images.to(torch::kFloat32);
  return (x - mean) / std;
}

}  // namespace dnd::datasets
