// The raw-layout KITTI fixture and the file helpers shared by the KITTI data tests (test_kitti_reader.cpp,
// test_kitti_folds.cpp).
#pragma once

#include "tests/test_support.h"  // first: Catch's CHECK before LibTorch's headers

#include <fmt/format.h>
#include <torch/torch.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <set>

#include "datasets/kitti_dataset.h"
#include "datasets/kitti_generator.h"
#include "src/core/config.h"
#include "src/core/constants.h"

namespace ds = dnd::datasets;
namespace fs = std::filesystem;

namespace kitti_fixture {

using dnd::kPi;
constexpr double kDt = 0.103;  // the reader's dt in these tests (the fixture's times.txt says 0.1036)

// What a pose file holds for a value: "%e" keeps 7 significant digits.
inline double as_written(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%e", v);
  return std::strtod(buf, nullptr);
}

// One fixture sequence in the raw layout (docs/design.md §8): a 2-D path at 1 m/frame embedded as KITTI camera
// poses, and images with a horizontal gradient and a moving vertical bar (R != G != B everywhere).
struct FixtureSequence {
  std::string id;
  int64_t frames = 0;
  int64_t width = 0, height = 0;
  std::vector<double> x, y, theta;   // frame i, theta unwrapped
  torch::Tensor images_2, images_3;  // (N, 3, H, W) uint8 RGB
  torch::Tensor poses;               // (N, 12) float64 as generated (before "%e")
};

inline torch::Tensor fixture_image(int64_t t, int64_t width, int64_t height, int64_t shift) {
  auto img = torch::empty({3, height, width}, torch::kUInt8);
  auto a = img.accessor<uint8_t, 3>();
  const int64_t bar = (5 + 2 * t) % (width - 8);
  for (int64_t r = 0; r < height; ++r) {
    for (int64_t c0 = 0; c0 < width; ++c0) {
      const int64_t c = std::min(c0 + shift, width - 1);  // image_3: image_2 shifted by `shift` pixels
      const double u = static_cast<double>(c) / width, v = static_cast<double>(r) / height;
      const bool on_bar = c >= bar && c < bar + 4;
      a[0][r][c0] = on_bar ? 250 : static_cast<uint8_t>(40 + 150 * u);
      a[1][r][c0] = on_bar ? 30 : static_cast<uint8_t>(200 - 100 * u + 30 * v);
      a[2][r][c0] = on_bar ? 120 : static_cast<uint8_t>(90 + 60 * v);
    }
  }
  return img;
}

// omega(t) in rad/frame; roll_pitch adds small roll and pitch and a ty wobble that the reader must ignore.
inline FixtureSequence make_sequence(const std::string& id, int64_t n, int64_t width, int64_t height,
                              const std::function<double(int64_t)>& omega, bool roll_pitch) {
  FixtureSequence s;
  s.id = id;
  s.frames = n;
  s.width = width;
  s.height = height;
  s.poses = torch::zeros({n, 12}, torch::kFloat64);
  auto p = s.poses.accessor<double, 2>();
  double x = 0, y = 0, th = 0;
  for (int64_t t = 0; t < n; ++t) {
    s.x.push_back(x);
    s.y.push_back(y);
    s.theta.push_back(th);
    const double phi = -th;
    double yaw[3][3] = {{std::cos(phi), 0, std::sin(phi)}, {0, 1, 0}, {-std::sin(phi), 0, std::cos(phi)}};
    double r[3][3];
    if (roll_pitch && t > 0) {  // R = R_yaw * R_x(a) * R_z(b), a and b about 0.01 rad
      const double a = 0.01 * std::sin(0.3 * t), b = 0.008 * std::cos(0.2 * t);
      const double rx[3][3] = {{1, 0, 0}, {0, std::cos(a), -std::sin(a)}, {0, std::sin(a), std::cos(a)}};
      const double rz[3][3] = {{std::cos(b), -std::sin(b), 0}, {std::sin(b), std::cos(b), 0}, {0, 0, 1}};
      double m[3][3];
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
          m[i][j] = 0;
          for (int k = 0; k < 3; ++k) m[i][j] += rx[i][k] * rz[k][j];
        }
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
          r[i][j] = 0;
          for (int k = 0; k < 3; ++k) r[i][j] += yaw[i][k] * m[k][j];
        }
    } else {
      std::copy(&yaw[0][0], &yaw[0][0] + 9, &r[0][0]);
    }
    const double ty = roll_pitch ? 0.01 * std::sin(1.0 * t) : 0.0;
    const double row[12] = {r[0][0], r[0][1], r[0][2], -y,      r[1][0], r[1][1],
                            r[1][2], ty,      r[2][0], r[2][1], r[2][2], x};
    for (int k = 0; k < 12; ++k) p[t][k] = row[k];
    x += std::cos(th);  // 1 m per frame
    y += std::sin(th);
    th += omega(t);
  }
  std::vector<torch::Tensor> i2, i3;
  for (int64_t t = 0; t < n; ++t) {
    i2.push_back(fixture_image(t, width, height, 0));
    i3.push_back(fixture_image(t, width, height, 2));
  }
  s.images_2 = torch::stack(i2);
  s.images_3 = torch::stack(i3);
  return s;
}

inline torch::Tensor times_for(int64_t n) {
  return torch::arange(n, torch::kFloat64) * 0.1036;
}

// The main fixture, written once per process (every SECTION reruns the test case body).
struct Fixture {
  dnd::testing::ScratchDir dir{"kitti_fixture"};
  std::vector<FixtureSequence> sequences;
  Fixture() {
    sequences.push_back(make_sequence(
        "00", 105, 310, 100, [](int64_t t) { return 0.02 * std::sin(0.1 * t); }, false));
    sequences.push_back(make_sequence(
        "01", 105, 310, 100, [](int64_t) { return 0.3; }, false));
    sequences.push_back(make_sequence(
        "02", 205, 310, 100, [](int64_t t) { return 0.02 * std::sin(0.1 * t); }, true));
    sequences.push_back(make_sequence(
        "03", 105, 150, 50, [](int64_t) { return -0.01; }, false));
    for (const auto& s : sequences) {
      ds::write_kitti_sequence(dir.path().string(), s.id, s.images_2, s.images_3, s.poses,
                               times_for(s.frames));
    }
  }
  const FixtureSequence& get(const std::string& id) const {
    for (const auto& s : sequences)
      if (s.id == id) return s;
    throw dnd::Error("no fixture sequence " + id);
  }
  dnd::KittiDataConfig config() const {
    dnd::KittiDataConfig c;
    c.dir = dir.path().string();
    c.dt = kDt;
    return c;
  }
};

inline const Fixture& fixture() {
  static Fixture f;
  return f;
}

inline torch::Tensor column(const torch::Tensor& state, int64_t k) {
  return state.select(1, k).to(torch::kFloat64);
}

// A small sequence for the error cases: N frames of W x H, straight at 1 m/frame.
inline void write_small(const fs::path& root, const std::string& id, int64_t n, int64_t width = 16,
                 int64_t height = 8) {
  const auto s = make_sequence(
      id, n, width, height, [](int64_t) { return 0.0; }, false);
  ds::write_kitti_sequence(root.string(), id, s.images_2, s.images_3, s.poses, times_for(n));
}

inline std::vector<std::string> lines_of(const fs::path& file) {
  std::ifstream in(file);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  return lines;
}

inline void write_lines(const fs::path& file, const std::vector<std::string>& lines) {
  std::ofstream out(file);
  for (const auto& l : lines) out << l << "\n";
}

inline std::vector<char> bytes_of(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

}  // namespace kitti_fixture