#include "datasets/kitti_dataset.h"

#include <fmt/format.h>
#include <torch/torch.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "src/core/check.h"
#include "src/core/constants.h"

namespace dnd::datasets {
namespace {

namespace fs = std::filesystem;

constexpr double kStdFloor = 1e-6;

void finish_stats(const std::vector<double>& sum, const std::vector<double>& sum_sq, double count,
                  std::vector<double>& mean, std::vector<double>& std_dev) {
  mean.resize(sum.size());
  std_dev.resize(sum.size());
  for (size_t c = 0; c < sum.size(); ++c) {
    mean[c] = sum[c] / count;
    const double var = std::max(0.0, sum_sq[c] / count - mean[c] * mean[c]);
    std_dev[c] = std::max(kStdFloor, std::sqrt(var));
  }
}


}  // namespace

// --- angles and states ------------------------------------------------------------------------------

double wrap_angle(double a) {
  return a - 2.0 * kPi * std::floor((a + kPi) / (2.0 * kPi));
}

torch::Tensor wrap_angle(const torch::Tensor& a) {
  return torch::remainder(a + kPi, 2.0 * kPi) - kPi;
}

torch::Tensor poses_to_states(const torch::Tensor& poses, double dt) {
  DND_CHECK(poses.dim() == 2 && poses.size(1) == 12 && poses.size(0) >= 2,
            "poses_to_states: expected poses (N >= 2, 12), got ", poses.sizes());
  DND_CHECK(dt > 0, "poses_to_states: dt must be > 0, got ", dt);
  const auto p = poses.to(torch::kFloat64);
  const int64_t n = p.size(0);
  const auto x = p.select(1, 11);
  const auto y = -p.select(1, 3);
  const auto theta = wrap_angle(torch::atan2(p.select(1, 8), p.select(1, 10)));
  const auto dx = x.slice(0, 1) - x.slice(0, 0, n - 1);
  const auto dy = y.slice(0, 1) - y.slice(0, 0, n - 1);
  const auto v = torch::sqrt(dx * dx + dy * dy) / dt;
  const auto omega = wrap_angle(theta.slice(0, 1) - theta.slice(0, 0, n - 1)) / dt;
  return torch::stack({x.slice(0, 0, n - 1), y.slice(0, 0, n - 1), theta.slice(0, 0, n - 1), v, omega}, 1);
}

// --- trajectories -----------------------------------------------------------------------------------

torch::Tensor KittiTrajectory::observations(int64_t begin, int64_t end) const {
  DND_CHECK(0 <= begin && begin < end && end <= length(), "KittiTrajectory ", name(), ": samples [", begin,
            ", ", end, ") outside [0, ", length(), ")");
  const auto current = frames.slice(0, begin + 1, end + 1).to(torch::kFloat32);
  const auto previous = frames.slice(0, begin, end).to(torch::kFloat32);
  return torch::cat({current, current - previous}, 1);
}

std::string KittiTrajectory::name() const {
  return fmt::format("{}/image_{}{}", sequence, camera, mirrored ? "/mirrored" : "");
}

KittiTrajectory mirror(const KittiTrajectory& t) {
  KittiTrajectory m = t;
  m.mirrored = !t.mirrored;
  m.frames = t.frames.flip({3});
  m.state = t.state.clone();
  m.state.select(1, 1).neg_();
  m.state.select(1, 4).neg_();
  // -theta lies in (-pi, pi]; +pi becomes -pi again so that theta stays in [-pi, pi).
  auto theta = m.state.select(1, 2);
  theta.neg_();
  theta.masked_fill_(theta >= static_cast<float>(kPi), static_cast<float>(-kPi));
  return m;
}

// --- folds and windows ------------------------------------------------------------------------------

int64_t kitti_fold_count(const std::string& scheme) {
  if (scheme == "kitti10") return 10;
  if (scheme == "kitti11") return 11;
  throw Error("KITTI fold scheme '" + scheme + "' is unknown: use kitti10 or kitti11 (kitti.data.folds)");
}

KittiFold kitti_fold(const std::string& scheme, int64_t index, int64_t val_sequences) {
  const int64_t count = kitti_fold_count(scheme);
  DND_CHECK(0 <= index && index < count, "KITTI fold ", index, " outside 0..", count - 1, " of ", scheme,
            " (kitti.data.fold)");
  std::vector<std::string> ids;
  for (int64_t s = 0; s <= 10; ++s) {
    if (scheme == "kitti10" && s == 1) continue;  // 01 (highway) is never used in KITTI-10
    ids.push_back(fmt::format("{:02d}", s));
  }
  KittiFold fold;
  fold.index = index;
  DND_CHECK(0 <= val_sequences && val_sequences + 2 <= count, "KITTI fold ", index, ": ", val_sequences,
            " validation sequences leave no training sequence (kitti.data.val_sequences)");
  const auto at = [&](int64_t i) { return ids[static_cast<size_t>(i % count)]; };
  fold.test = at(index);
  for (int64_t i = 1; i < count; ++i) (i <= val_sequences ? fold.val : fold.train).push_back(at(index + i));
  std::sort(fold.train.begin(), fold.train.end());
  return fold;
}

std::vector<KittiWindow> training_windows(const std::vector<KittiTrajectory>& trajectories, int64_t length,
                                          int64_t stride) {
  DND_CHECK(length >= 1 && stride >= 1, "training_windows: length and stride must be >= 1, got ", length,
            ", ", stride);
  std::vector<KittiWindow> out;
  for (size_t i = 0; i < trajectories.size(); ++i) {
    for (int64_t start = 0; start + length <= trajectories[i].length(); start += stride) {
      out.push_back({static_cast<int64_t>(i), start, length});
    }
  }
  return out;
}

std::vector<KittiWindow> disjoint_windows(const std::vector<KittiTrajectory>& trajectories, int64_t length) {
  return training_windows(trajectories, length, length);
}

// --- statistics -------------------------------------------------------------------------------------

torch::Tensor KittiStats::to_tensor() const {
  std::vector<double> flat;
  for (const auto* v : {&image_mean, &image_std, &diff_mean, &diff_std, &state_mean, &state_std}) {
    flat.insert(flat.end(), v->begin(), v->end());
  }
  DND_CHECK(flat.size() == 22, "KittiStats::to_tensor: expected 22 values, have ", flat.size());
  return torch::tensor(flat, torch::TensorOptions().dtype(torch::kFloat64));
}

KittiStats KittiStats::from_tensor(const torch::Tensor& t) {
  DND_CHECK(t.numel() == 22, "KittiStats::from_tensor: expected 22 values, got ", t.numel(),
            " (a checkpoint of another format?)");
  const auto c = t.to(torch::kCPU, torch::kFloat64).contiguous().view({-1});
  const double* p = c.data_ptr<double>();
  KittiStats s;
  size_t at = 0;
  for (auto* v : {&s.image_mean, &s.image_std, &s.diff_mean, &s.diff_std, &s.state_mean, &s.state_std}) {
    const size_t n = (v == &s.state_mean || v == &s.state_std) ? 5 : 3;
    v->assign(p + at, p + at + n);
    at += n;
  }
  return s;
}

KittiStats compute_kitti_stats(const std::vector<KittiTrajectory>& trajectories) {
  DND_CHECK(!trajectories.empty(), "compute_kitti_stats: no trajectories");
  std::vector<double> img_sum(3), img_sq(3), diff_sum(3), diff_sq(3), st_sum(5), st_sq(5);
  double pixels = 0, samples = 0;
  for (const auto& t : trajectories) {
    const int64_t length = t.length();
    DND_CHECK(t.frames.dim() == 4 && t.frames.size(0) == length + 1 && t.frames.size(1) == 3 &&
                  t.frames.scalar_type() == torch::kUInt8,
              "compute_kitti_stats: ", t.name(), " has frames ", t.frames.sizes(), " ",
              t.frames.scalar_type(), " for ", length, " samples (expected (L + 1, 3, H, W) uint8)");
    // Exact integer sums over the bytes: fast, and no rounding in the means.
    const auto frames = t.frames.contiguous();
    const uint8_t* base = frames.data_ptr<uint8_t>();
    const int64_t plane = frames.size(2) * frames.size(3);
    for (int64_t c = 0; c < 3; ++c) {
      int64_t sum = 0, sum_sq = 0, dsum = 0, dsum_sq = 0;
      for (int64_t f = 1; f <= length; ++f) {
        const uint8_t* cur = base + (f * 3 + c) * plane;
        const uint8_t* prev = base + ((f - 1) * 3 + c) * plane;
        for (int64_t i = 0; i < plane; ++i) {
          const int64_t v = cur[i], d = v - prev[i];
          sum += v;
          sum_sq += v * v;
          dsum += d;
          dsum_sq += d * d;
        }
      }
      img_sum[static_cast<size_t>(c)] += static_cast<double>(sum);
      img_sq[static_cast<size_t>(c)] += static_cast<double>(sum_sq);
      diff_sum[static_cast<size_t>(c)] += static_cast<double>(dsum);
      diff_sq[static_cast<size_t>(c)] += static_cast<double>(dsum_sq);
    }
    pixels += static_cast<double>(length) * t.frames.size(2) * t.frames.size(3);
    const auto s = t.state.to(torch::kFloat64);
    const auto sum = s.sum(0), sq = (s * s).sum(0);
    for (int64_t k = 0; k < 5; ++k) {
      st_sum[static_cast<size_t>(k)] += sum[k].item<double>();
      st_sq[static_cast<size_t>(k)] += sq[k].item<double>();
    }
    samples += static_cast<double>(length);
  }
  KittiStats stats;
  finish_stats(img_sum, img_sq, pixels, stats.image_mean, stats.image_std);
  finish_stats(diff_sum, diff_sq, pixels, stats.diff_mean, stats.diff_std);
  finish_stats(st_sum, st_sq, samples, stats.state_mean, stats.state_std);
  stats.state_mean[2] = 0.0;  // an angle is not shifted or scaled
  stats.state_std[2] = 1.0;
  return stats;
}

// --- writing ----------------------------------------------------------------------------------------

void write_kitti_sequence(const std::string& root, const std::string& id, const torch::Tensor& images_2,
                          const torch::Tensor& images_3, const torch::Tensor& poses,
                          const torch::Tensor& times) {
  DND_CHECK(is_kitti_sequence_id(id), "write_kitti_sequence: sequence id must be two digits, got '", id, "'");
  DND_CHECK(images_2.dim() == 4 && images_2.size(1) == 3 && images_2.scalar_type() == torch::kUInt8,
            "write_kitti_sequence: images_2 must be (N, 3, H, W) uint8, got ", images_2.sizes(), " ",
            images_2.scalar_type());
  DND_CHECK(images_3.sizes() == images_2.sizes() && images_3.scalar_type() == torch::kUInt8,
            "write_kitti_sequence: images_3 must match images_2 ", images_2.sizes(), ", got ",
            images_3.sizes());
  const int64_t n = images_2.size(0);
  DND_CHECK(poses.dim() == 2 && poses.size(0) == n && poses.size(1) == 12,
            "write_kitti_sequence: poses must be (", n, ", 12), got ", poses.sizes());
  DND_CHECK(times.dim() == 1 && times.size(0) == n, "write_kitti_sequence: times must be (", n, "), got ",
            times.sizes());
  const fs::path folder = fs::path(root) / "sequences" / id;
  for (const char* camera : {"image_2", "image_3"}) fs::create_directories(folder / camera);
  fs::create_directories(fs::path(root) / "poses");

  const int height = static_cast<int>(images_2.size(2)), width = static_cast<int>(images_2.size(3));
  for (int c = 0; c < 2; ++c) {
    // HWC RGB -> BGR for OpenCV.
    const auto hwc = (c == 0 ? images_2 : images_3).permute({0, 2, 3, 1}).flip({3}).contiguous();
    const uint8_t* base = hwc.data_ptr<uint8_t>();
    for (int64_t i = 0; i < n; ++i) {
      const cv::Mat bgr(height, width, CV_8UC3,
                        const_cast<uint8_t*>(base + i * static_cast<int64_t>(height) * width * 3));
      const fs::path png = folder / (c == 0 ? "image_2" : "image_3") / fmt::format("{:06d}.png", i);
      DND_CHECK(cv::imwrite(png.string(), bgr, {cv::IMWRITE_PNG_COMPRESSION, 3}), "cannot write '",
                png.string(), "': check that the folder is writable and the disk not full");
    }
  }

  char buf[32];
  const auto p = poses.to(torch::kFloat64).contiguous();
  const auto pa = p.accessor<double, 2>();
  std::string pose_text;
  for (int64_t i = 0; i < n; ++i) {
    for (int64_t k = 0; k < 12; ++k) {
      std::snprintf(buf, sizeof(buf), k == 0 ? "%e" : " %e", pa[i][k]);
      pose_text += buf;
    }
    pose_text += '\n';
  }
  const auto t = times.to(torch::kFloat64).contiguous();
  const auto ta = t.accessor<double, 1>();
  std::string times_text;
  for (int64_t i = 0; i < n; ++i) {
    std::snprintf(buf, sizeof(buf), "%e\n", ta[i]);
    times_text += buf;
  }
  for (const auto& [file, text] : {std::pair{fs::path(root) / "poses" / (id + ".txt"), &pose_text},
                                   std::pair{folder / "times.txt", &times_text}}) {
    std::ofstream out(file);
    out << *text;
    DND_CHECK(out, "cannot write '", file.string(),
              "': check that the folder is writable and the disk not full");
  }
}

}  // namespace dnd::datasets
