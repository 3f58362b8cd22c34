#include "tests/test_support.h"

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
#include "src/core/constants.h"
#include "datasets/kitti_generator.h"
#include "src/core/config.h"

namespace ds = dnd::datasets;
namespace fs = std::filesystem;
using Catch::Contains;

namespace {

using dnd::kPi;
constexpr double kDt = 0.103;  // the reader's dt in these tests (the fixture's times.txt says 0.1036)

// What a pose file holds for a value: "%e" keeps 7 significant digits.
double as_written(double v) {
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

torch::Tensor fixture_image(int64_t t, int64_t width, int64_t height, int64_t shift) {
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
FixtureSequence make_sequence(const std::string& id, int64_t n, int64_t width, int64_t height,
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

torch::Tensor times_for(int64_t n) {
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

const Fixture& fixture() {
  static Fixture f;
  return f;
}

torch::Tensor column(const torch::Tensor& state, int64_t k) {
  return state.select(1, k).to(torch::kFloat64);
}

// A small sequence for the error cases: N frames of W x H, straight at 1 m/frame.
void write_small(const fs::path& root, const std::string& id, int64_t n, int64_t width = 16,
                 int64_t height = 8) {
  const auto s = make_sequence(
      id, n, width, height, [](int64_t) { return 0.0; }, false);
  ds::write_kitti_sequence(root.string(), id, s.images_2, s.images_3, s.poses, times_for(n));
}

std::vector<std::string> lines_of(const fs::path& file) {
  std::ifstream in(file);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  return lines;
}

void write_lines(const fs::path& file, const std::vector<std::string>& lines) {
  std::ofstream out(file);
  for (const auto& l : lines) out << l << "\n";
}

std::vector<char> bytes_of(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

}  // namespace

TEST_CASE("kitti reader: states, velocities, alignment, mirror and resize on the raw-layout fixture",
          "[kitti][data]") {
  const Fixture& fx = fixture();
  const ds::KittiReader reader(fx.config());
  REQUIRE(reader.sequences() == std::vector<std::string>{"00", "01", "02", "03"});
  CHECK(reader.frames("02") == 205);
  CHECK_THROWS_WITH(reader.frames("07"), Contains("'07'") && Contains("present: 00, 01, 02, 03"));

  SECTION("wrap_angle and poses_to_states by hand") {
    CHECK(ds::wrap_angle(kPi) == Approx(-kPi));
    CHECK(ds::wrap_angle(-kPi) == Approx(-kPi));
    CHECK(ds::wrap_angle(3 * kPi + 0.5) == Approx(-kPi + 0.5));
    CHECK(ds::wrap_angle(-0.25) == Approx(-0.25));
    const auto wrapped = ds::wrap_angle(torch::tensor({kPi - 0.1 + 0.2, -kPi - 0.3, 0.7}, torch::kFloat64));
    CHECK(dnd::testing::max_abs_diff(wrapped, torch::tensor({-kPi + 0.1, kPi - 0.3, 0.7}, torch::kFloat64)) <
          1e-12);
    // Two frames: identity, then 3 m forward and 4 m left of it, turned by +0.5 rad (phi = -0.5).
    auto poses = torch::zeros({3, 12}, torch::kFloat64);
    for (int64_t i = 0; i < 3; ++i) {
      const double th = 0.5 * i, phi = -th;
      const double row[12] = {std::cos(phi),  0, std::sin(phi), -4.0 * i, 0, 1, 0, 0,
                              -std::sin(phi), 0, std::cos(phi), 3.0 * i};
      for (int k = 0; k < 12; ++k) poses[i][k] = row[k];
    }
    const auto s = ds::poses_to_states(poses, 0.5);
    REQUIRE(s.sizes() == torch::IntArrayRef({2, 5}));
    CHECK(s.scalar_type() == torch::kFloat64);
    const auto expected =
        torch::tensor({0.0, 0.0, 0.0, 10.0, 1.0, 3.0, 4.0, 0.5, 10.0, 1.0}, torch::kFloat64);
    CHECK(dnd::testing::max_abs_diff(s.reshape({-1}), expected) < 1e-12);
  }

  SECTION("(a) state round trip and (c) alignment: sample j is frame j + 1, L = N - 2") {
    for (const auto& id : {"00", "01", "02", "03"}) {
      const auto& s = fx.get(id);
      const auto t = reader.load(id, 2, false);
      INFO("sequence " << id);
      REQUIRE(t.length() == s.frames - 2);
      REQUIRE(t.state.sizes() == torch::IntArrayRef({s.frames - 2, 5}));
      CHECK(t.state.scalar_type() == torch::kFloat32);
      REQUIRE(t.frames.size(0) == s.frames - 1);
      double worst_xy = 0, worst_theta = 0;
      const auto st = t.state.to(torch::kFloat64);
      const auto a = st.accessor<double, 2>();
      const auto p = s.poses.accessor<double, 2>();
      for (int64_t j = 0; j < t.length(); ++j) {
        const size_t f = static_cast<size_t>(j + 1);
        worst_xy = std::max(worst_xy, std::abs(a[j][0] - s.x[f]) / std::max(1.0, std::abs(s.x[f])));
        worst_xy = std::max(worst_xy, std::abs(a[j][1] - s.y[f]) / std::max(1.0, std::abs(s.y[f])));
        // theta = atan2(r31, r33): for the sequence with roll and pitch, that, not the generating yaw.
        const double expected = std::atan2(p[j + 1][8], p[j + 1][10]);
        worst_theta = std::max(worst_theta, std::abs(ds::wrap_angle(a[j][2] - expected)));
        CHECK(a[j][2] >= -kPi - 1e-6);
        CHECK(a[j][2] < kPi + 1e-6);
      }
      CHECK(worst_xy < 1e-5);
      CHECK(worst_theta < 1e-5);
    }
    // The roll and pitch of sequence 02 move theta only a little from the generating yaw.
    const auto t2 = reader.load("02", 2, false);
    const auto& s2 = fx.get("02");
    for (int64_t j = 0; j < t2.length(); j += 17) {
      CHECK(std::abs(ds::wrap_angle(t2.state[j][2].item<double>() - s2.theta[static_cast<size_t>(j + 1)])) <
            1e-3);
    }

    // Pass-through size (150x50): the frames are the written images exactly, in RGB order.
    const auto& s3 = fx.get("03");
    const auto t3 = reader.load("03", 2, false);
    CHECK(torch::equal(t3.frames, s3.images_2.slice(0, 0, s3.frames - 1)));
    const auto t3r = reader.load("03", 3, false);
    CHECK(torch::equal(t3r.frames, s3.images_3.slice(0, 0, s3.frames - 1)));
    CHECK_FALSE(torch::equal(t3r.frames, t3.frames));
    const auto obs = t3.observations(0, t3.length());
    REQUIRE(obs.sizes() == torch::IntArrayRef({t3.length(), 6, 50, 150}));
    const auto img = s3.images_2.to(torch::kFloat32);
    for (int64_t j : {int64_t{0}, int64_t{1}, int64_t{50}, t3.length() - 1}) {
      INFO("sample " << j);
      CHECK(torch::equal(obs[j].slice(0, 0, 3), img[j + 1]));
      CHECK(torch::equal(obs[j].slice(0, 3, 6), img[j + 1] - img[j]));
    }
    CHECK(torch::equal(t3.observations(10, 20), obs.slice(0, 10, 20)));
    CHECK_THROWS_WITH(t3.observations(5, t3.length() + 1), Contains("outside"));
  }

  SECTION("(b) velocities: forward differences over the configured dt, theta wrapping across +-pi") {
    const auto t1 = reader.load("01", 2, false);  // constant 0.3 rad/frame: theta crosses +-pi many times
    const auto theta = column(t1.state, 2);
    CHECK(theta.max().item<double>() > 2.9);
    CHECK(theta.min().item<double>() < -2.9);
    const auto jumps = theta.slice(0, 1) - theta.slice(0, 0, -1);
    CHECK((jumps < -kPi).sum().item<int64_t>() >= 4);  // wrapped from +pi to -pi, yet omega stays 0.3/dt
    CHECK(dnd::testing::max_abs_diff(column(t1.state, 4) * kDt,
                                     torch::full({t1.length()}, 0.3, torch::kFloat64)) < 1e-5);
    for (const auto& id : {"00", "02"}) {
      const auto& s = fx.get(id);
      const auto t = reader.load(id, 2, false);
      const auto a = t.state.to(torch::kFloat64);
      const auto p = s.poses.accessor<double, 2>();
      double worst_v = 0, worst_w = 0;
      for (int64_t j = 0; j < t.length(); ++j) {
        // Motion j+1 -> j+2 from the values in the pose file.
        const double dx = as_written(p[j + 2][11]) - as_written(p[j + 1][11]);
        const double dy = -as_written(p[j + 2][3]) + as_written(p[j + 1][3]);
        const double v = std::hypot(dx, dy) / kDt;
        const double w = ds::wrap_angle(std::atan2(as_written(p[j + 2][8]), as_written(p[j + 2][10])) -
                                        std::atan2(as_written(p[j + 1][8]), as_written(p[j + 1][10]))) /
                         kDt;
        worst_v = std::max(worst_v, std::abs(a[j][3].item<double>() - v));
        worst_w = std::max(worst_w, std::abs(a[j][4].item<double>() - w));
        if (std::string(id) == "00") {  // and against the generating motion (1 m/frame, omega(t))
          CHECK(a[j][3].item<double>() * kDt == Approx(1.0).margin(2e-4));
          CHECK(a[j][4].item<double>() * kDt == Approx(0.02 * std::sin(0.1 * (j + 1))).margin(1e-5));
        }
      }
      CHECK(worst_v < 1e-4);
      CHECK(worst_w < 1e-5);
    }
  }

  SECTION("(d) mirror: frames flipped along the width, y, theta, omega negated") {
    for (const auto& id : {"01", "03"}) {
      const auto plain = reader.load(id, 3, false);
      const auto mirrored = reader.load(id, 3, true);
      CHECK(mirrored.mirrored);
      CHECK(mirrored.name() == std::string(id) + "/image_3/mirrored");
      CHECK(plain.name() == std::string(id) + "/image_3");
      CHECK(torch::equal(mirrored.frames, plain.frames.flip({3})));
      CHECK(mirrored.frames[1][0][0][0].item<int>() ==
            plain.frames[1][0][0][plain.frames.size(3) - 1].item<int>());
      CHECK_FALSE(torch::equal(mirrored.frames, plain.frames));  // the content is not symmetric
      const auto a = plain.state.to(torch::kFloat64), b = mirrored.state.to(torch::kFloat64);
      CHECK(torch::equal(b.select(1, 0), a.select(1, 0)));
      CHECK(torch::equal(b.select(1, 3), a.select(1, 3)));
      CHECK(torch::equal(b.select(1, 1), -a.select(1, 1)));
      CHECK(torch::equal(b.select(1, 4), -a.select(1, 4)));
      CHECK(ds::wrap_angle(b.select(1, 2) + a.select(1, 2)).abs().max().item<double>() < 1e-6);
      CHECK(b.select(1, 2).max().item<double>() < kPi + 1e-6);
      // The difference image commutes with the flip.
      CHECK(torch::equal(mirrored.observations(3, 7), plain.observations(3, 7).flip({3})));
      // Mirroring twice gives the original back.
      const auto twice = ds::mirror(mirrored);
      CHECK_FALSE(twice.mirrored);
      CHECK(torch::equal(twice.frames, plain.frames));
    }
  }

  SECTION("(e) resize to 50x150 (area), RGB kept, difference range within [-255, 255]") {
    const auto& s = fx.get("00");
    const auto t = reader.load("00", 2, false);
    REQUIRE(t.frames.sizes() == torch::IntArrayRef({s.frames - 1, 3, 50, 150}));
    CHECK(t.frames.scalar_type() == torch::kUInt8);
    // Frame 7 against OpenCV's area resize of the written image.
    const auto hwc = s.images_2[7].permute({1, 2, 0}).contiguous();
    cv::Mat src(static_cast<int>(s.height), static_cast<int>(s.width), CV_8UC3, hwc.data_ptr<uint8_t>());
    cv::Mat dst;
    cv::resize(src, dst, cv::Size(150, 50), 0, 0, cv::INTER_AREA);
    const auto expected = torch::from_blob(dst.data, {50, 150, 3}, torch::kUInt8).permute({2, 0, 1});
    CHECK(torch::equal(t.frames[7], expected));
    const auto obs = t.observations(0, t.length());
    CHECK(obs.slice(1, 0, 3).min().item<float>() >= 0);
    CHECK(obs.slice(1, 0, 3).max().item<float>() <= 255);
    CHECK(obs.slice(1, 3, 6).min().item<float>() >= -255);
    CHECK(obs.slice(1, 3, 6).max().item<float>() <= 255);
    CHECK(obs.slice(1, 3, 6).abs().max().item<float>() > 100);  // the bar moves: large differences exist
    // Channels differ (no grey conversion, no swap back and forth that loses the order).
    CHECK((t.frames[5][0].to(torch::kInt32) - t.frames[5][2].to(torch::kInt32)).abs().sum().item<int64_t>() >
          0);
    // Other interpolations are honoured and give other bytes.
    auto nearest_config = fx.config();
    nearest_config.interpolation = "nearest";
    const auto tn = ds::KittiReader(nearest_config).load("00", 2, false);
    REQUIRE(tn.frames.sizes() == t.frames.sizes());
    CHECK_FALSE(torch::equal(tn.frames, t.frames));
    // A different target size.
    auto small_config = fx.config();
    small_config.image_height = 20;
    small_config.image_width = 64;
    CHECK(ds::KittiReader(small_config).load("03", 2, false).frames.sizes() ==
          torch::IntArrayRef({104, 3, 20, 64}));
  }

  SECTION("the cache gives the same trajectories, and a changed file invalidates it") {
    dnd::testing::ScratchDir cache("kitti_cache");
    auto config = fx.config();
    config.cache_dir = cache.file("c");
    const ds::KittiReader cached(config);
    const auto first = cached.load("00", 2, false);
    int64_t files = 0;
    for (const auto& e : fs::directory_iterator(config.cache_dir)) files += e.is_regular_file();
    CHECK(files == 1);
    const auto second = cached.load("00", 2, false);
    CHECK(torch::equal(first.frames, second.frames));
    CHECK(torch::equal(first.frames, reader.load("00", 2, false).frames));
    CHECK(torch::equal(first.state, second.state));
    // Zeroed bytes in the cache (bit rot, a partial copy) fail its checksum: the frames come from the images.
    fs::path entry;
    for (const auto& e : fs::directory_iterator(config.cache_dir)) entry = e.path();
    {
      std::fstream rotted(entry, std::ios::in | std::ios::out | std::ios::binary);
      rotted.seekp(64);
      const std::string zeros(256, '\0');
      rotted.write(zeros.data(), static_cast<std::streamsize>(zeros.size()));
    }
    CHECK(torch::equal(cached.load("00", 2, false).frames, first.frames));
    CHECK(torch::equal(cached.load("00", 2, false).frames, first.frames));  // from the rewritten cache
    // Another size is another cache entry.
    config.image_width = 64;
    config.image_height = 20;
    CHECK(ds::KittiReader(config).load("00", 2, false).frames.size(3) == 64);
    files = 0;
    for (const auto& e : fs::directory_iterator(config.cache_dir)) files += e.is_regular_file();
    CHECK(files == 2);
  }
}

TEST_CASE("kitti folds, load_all order, windows and statistics", "[kitti][data]") {
  SECTION("(f) folds: kitti10 never uses 01, kitti11 does") {
    CHECK(ds::kitti_fold_count("kitti10") == 10);
    CHECK(ds::kitti_fold_count("kitti11") == 11);
    const std::vector<std::string> k10 = {"00", "02", "03", "04", "05", "06", "07", "08", "09", "10"};
    for (int64_t k = 0; k < 10; ++k) {
      const auto f = ds::kitti_fold("kitti10", k);
      CHECK(f.index == k);
      CHECK(f.test == k10[static_cast<size_t>(k)]);
      REQUIRE(f.train.size() == 9);
      std::set<std::string> all(f.train.begin(), f.train.end());
      all.insert(f.test);
      CHECK(all == std::set<std::string>(k10.begin(), k10.end()));
      CHECK(all.count("01") == 0);
    }
    const auto f11 = ds::kitti_fold("kitti11", 0);
    CHECK(f11.test == "00");
    REQUIRE(f11.train.size() == 10);
    CHECK(f11.train[0] == "01");
    CHECK(ds::kitti_fold("kitti11", 1).test == "01");
    CHECK(ds::kitti_fold("kitti11", 10).test == "10");
    CHECK_THROWS_WITH(ds::kitti_fold("kitti10", 10), Contains("0..9"));
    CHECK_THROWS_WITH(ds::kitti_fold("kitti12", 0), Contains("kitti10 or kitti11"));
  }

  const Fixture& fx = fixture();
  const ds::KittiReader reader(fx.config());

  SECTION("(g) load_all order and window counts") {
    // Training sequences of kitti10 fold 0 that the fixture holds: 02 and 03 (never 01).
    const auto fold = ds::kitti_fold("kitti10", 0);
    std::vector<std::string> train;
    for (const auto& s : fold.train) {
      for (const auto& present : reader.sequences())
        if (s == present) train.push_back(s);
    }
    REQUIRE(train == std::vector<std::string>{"02", "03"});
    const auto trajectories = reader.load_all(train);
    REQUIRE(trajectories.size() == 8);
    const std::vector<std::string> names = {
        "02/image_2", "02/image_2/mirrored", "02/image_3", "02/image_3/mirrored",
        "03/image_2", "03/image_2/mirrored", "03/image_3", "03/image_3/mirrored"};
    for (size_t i = 0; i < names.size(); ++i) CHECK(trajectories[i].name() == names[i]);
    for (const auto& t : trajectories) CHECK(t.sequence != "01");

    // Training windows: length 10, stride 5: 2 cameras x 2 mirror x (floor((L - 10) / 5) + 1) per sequence.
    const auto windows = ds::training_windows(trajectories, 10, 5);
    const int64_t per_02 = (203 - 10) / 5 + 1, per_03 = (103 - 10) / 5 + 1;
    CHECK(windows.size() == static_cast<size_t>(4 * per_02 + 4 * per_03));
    for (const auto& w : windows) {
      CHECK(w.length == 10);
      CHECK(w.start % 5 == 0);
      CHECK(w.start + w.length <= trajectories[static_cast<size_t>(w.trajectory)].length());
    }
    CHECK(windows[1].start == 5);
    CHECK(windows[static_cast<size_t>(per_02)].trajectory == 1);
    CHECK(windows[static_cast<size_t>(per_02)].start == 0);

    // Evaluation: 4 * floor(L / 100) disjoint windows of the held-out sequence.
    const auto held_out = reader.load_all({fold.test});  // 00: L = 103
    REQUIRE(held_out.size() == 4);
    const auto eval = ds::disjoint_windows(held_out, 100);
    CHECK(eval.size() == 4);
    for (size_t i = 0; i < eval.size(); ++i) {
      CHECK(eval[i].trajectory == static_cast<int64_t>(i));
      CHECK(eval[i].start == 0);
      CHECK(eval[i].length == 100);
    }
    const auto eval_02 = ds::disjoint_windows(reader.load_all({"02"}), 100);  // L = 203: 2 each
    REQUIRE(eval_02.size() == 8);
    CHECK(eval_02[0].start == 0);
    CHECK(eval_02[1].start == 100);
    CHECK(eval_02[1].trajectory == 0);
    CHECK(eval_02[2].trajectory == 1);

    // One camera, no mirror: one trajectory per sequence.
    auto config = fx.config();
    config.both_cameras = false;
    config.mirror = false;
    const auto single = ds::KittiReader(config).load_all({"00", "01"});
    REQUIRE(single.size() == 2);
    CHECK(single[1].name() == "01/image_2");
    // kitti11 fold 1 holds out 01.
    CHECK(ds::disjoint_windows(reader.load_all({ds::kitti_fold("kitti11", 1).test}), 100).size() == 4);
  }

  SECTION("statistics on a constant-colour fixture: mean = colour, diff = 0; theta fixed; round trips") {
    dnd::testing::ScratchDir dir("kitti_stats");
    const int64_t n = 6;
    auto s = make_sequence(
        "00", n, 16, 8, [](int64_t) { return 0.0; }, false);  // straight at 1 m/frame
    s.images_2.select(1, 0).fill_(10);
    s.images_2.select(1, 1).fill_(120);
    s.images_2.select(1, 2).fill_(230);
    s.images_3.copy_(s.images_2);
    ds::write_kitti_sequence(dir.path().string(), "00", s.images_2, s.images_3, s.poses, times_for(n));
    dnd::KittiDataConfig config;
    config.dir = dir.path().string();
    config.image_height = 8;
    config.image_width = 16;
    config.dt = 0.5;
    const auto trajectories = ds::KittiReader(config).load_all({"00"});
    REQUIRE(trajectories.size() == 4);
    const auto stats = ds::compute_kitti_stats(trajectories);
    const std::vector<double> colour = {10, 120, 230};
    for (size_t c = 0; c < 3; ++c) {
      CHECK(stats.image_mean[c] == Approx(colour[c]).margin(1e-9));
      CHECK(stats.image_std[c] == Approx(1e-6).margin(1e-12));
      CHECK(stats.diff_mean[c] == Approx(0).margin(1e-12));
      CHECK(stats.diff_std[c] == Approx(1e-6).margin(1e-12));
    }
    // Samples j = 0..3: x = 1..4 (mean 2.5, population std sqrt(1.25)); y = 0 (+ -0 mirrored); v = 2 m/s.
    CHECK(stats.state_mean[0] == Approx(2.5).epsilon(1e-6));
    CHECK(stats.state_std[0] == Approx(std::sqrt(1.25)).epsilon(1e-6));
    CHECK(stats.state_mean[1] == Approx(0).margin(1e-5));
    CHECK(stats.state_std[1] == Approx(1e-6).margin(1e-5));
    CHECK(stats.state_mean[2] == 0.0);
    CHECK(stats.state_std[2] == 1.0);
    CHECK(stats.state_mean[3] == Approx(2.0).epsilon(1e-5));
    CHECK(stats.state_std[3] >= 1e-6);
    CHECK(stats.state_std[3] < 1e-4);
    CHECK(stats.state_mean[4] == Approx(0).margin(1e-9));

    const auto flat = stats.to_tensor();
    REQUIRE(flat.numel() == 22);
    const auto back = ds::KittiStats::from_tensor(flat);
    CHECK(back.image_mean == stats.image_mean);
    CHECK(back.diff_std == stats.diff_std);
    CHECK(back.state_mean == stats.state_mean);
    CHECK(back.state_std == stats.state_std);
    CHECK_THROWS_WITH(ds::KittiStats::from_tensor(torch::zeros({21}, torch::kFloat64)), Contains("22"));

    // The frames are constant per channel, so every observation equals its channel's mean: (obs - mean) / std
    // is 0 everywhere (the model's normaliser, KittiModelImpl::normalize_observations, applies exactly this).
    const auto obs = trajectories[0].observations(0, 4).to(torch::kFloat64);
    std::vector<double> mean = stats.image_mean, std_dev = stats.image_std;
    mean.insert(mean.end(), stats.diff_mean.begin(), stats.diff_mean.end());
    std_dev.insert(std_dev.end(), stats.diff_std.begin(), stats.diff_std.end());
    REQUIRE(mean.size() == 6);
    const auto normalised = (obs - torch::tensor(mean, torch::kFloat64).view({1, 6, 1, 1})) /
                            torch::tensor(std_dev, torch::kFloat64).view({1, 6, 1, 1});
    CHECK(normalised.abs().max().item<double>() < 1e-3);
    // x of the first sample is 1 m on a path whose x has mean 2.5 and variance 1.25.
    CHECK((trajectories[0].state[0][0].item<double>() - stats.state_mean[0]) / stats.state_std[0] ==
          Approx((1 - 2.5) / std::sqrt(1.25)).epsilon(1e-5));

    // Hand-computed image statistics on two frames of known values: samples are frames 1..L only.
    ds::KittiTrajectory t;
    t.sequence = "00";
    t.frames = torch::zeros({3, 3, 1, 2}, torch::kUInt8);
    t.frames[0].fill_(200);  // frame 0 is no sample's image: only its difference counts
    t.frames[1].fill_(10);
    t.frames[2].fill_(30);
    t.state = torch::zeros({2, 5});
    const auto hand = ds::compute_kitti_stats({t});
    CHECK(hand.image_mean[0] == Approx(20));
    CHECK(hand.image_std[1] == Approx(10));
    CHECK(hand.diff_mean[2] == Approx((-190.0 + 20.0) / 2));
    CHECK(hand.diff_std[0] == Approx(105));
  }
}

TEST_CASE("kitti reader rejects malformed data with the file and the fix", "[kitti][data]") {
  dnd::testing::ScratchDir dir("kitti_bad");
  const fs::path root = dir.path();
  dnd::KittiDataConfig config;
  config.dir = root.string();
  config.image_height = 8;
  config.image_width = 16;

  SECTION("no data at all, and a folder without sequences") {
    config.dir = (root / "nothing").string();
    CHECK_THROWS_WITH(ds::KittiReader(config),
                      Contains("nothing/sequences") && Contains("dnd generate-kitti"));
    fs::create_directories(root / "sequences" / "00" / "image_2");  // no poses: not a sequence
    config.dir = root.string();
    CHECK_THROWS_WITH(ds::KittiReader(config), Contains("no KITTI sequences") && Contains("poses/NN.txt"));
  }

  SECTION("a good sequence loads; a missing pose line is rejected") {
    write_small(root, "00", 5);
    CHECK(ds::KittiReader(config).frames("00") == 5);
    auto lines = lines_of(root / "poses" / "00.txt");
    lines.pop_back();
    write_lines(root / "poses" / "00.txt", lines);
    CHECK_THROWS_WITH(ds::KittiReader(config),
                      Contains("poses/00.txt") && Contains("4 pose lines") && Contains("5 images"));
  }

  SECTION("a non-finite or short pose line names the line") {
    write_small(root, "00", 5);
    auto lines = lines_of(root / "poses" / "00.txt");
    const auto good = lines[2];
    lines[2] = "nan" + good.substr(good.find(' '));
    write_lines(root / "poses" / "00.txt", lines);
    CHECK_THROWS_WITH(ds::KittiReader(config),
                      Contains("00.txt' line 3") && Contains("non-finite") && Contains("generate-kitti"));
    lines[2] = good.substr(0, good.rfind(' '));
    write_lines(root / "poses" / "00.txt", lines);
    CHECK_THROWS_WITH(ds::KittiReader(config), Contains("line 3 has 11 numbers") && Contains("needs 12"));
    lines[2] = good + " abc";
    write_lines(root / "poses" / "00.txt", lines);
    CHECK_THROWS_WITH(ds::KittiReader(config), Contains("line 3") && Contains("not a list of numbers"));
  }

  SECTION("a gap in the image names") {
    write_small(root, "00", 5);
    fs::remove(root / "sequences" / "00" / "image_2" / "000002.png");
    CHECK_THROWS_WITH(ds::KittiReader(config),
                      Contains("image_2") && Contains("gap") && Contains("000002.png is missing"));
  }

  SECTION("a badly named image") {
    write_small(root, "00", 5);
    fs::copy_file(root / "sequences" / "00" / "image_2" / "000001.png",
                  root / "sequences" / "00" / "image_2" / "frame7.png");
    CHECK_THROWS_WITH(ds::KittiReader(config), Contains("frame7.png") && Contains("%06d.png"));
  }

  SECTION("camera counts that disagree, and a missing camera folder") {
    write_small(root, "00", 5);
    fs::remove(root / "sequences" / "00" / "image_3" / "000004.png");
    CHECK_THROWS_WITH(ds::KittiReader(config), Contains("image_2 has 5 images") &&
                                                   Contains("image_3 has 4") && Contains("same frames"));
    fs::remove_all(root / "sequences" / "00" / "image_3");
    CHECK_THROWS_WITH(ds::KittiReader(config), Contains("image_3' is missing"));
    config.both_cameras = false;  // then image_3 is not needed
    CHECK(ds::KittiReader(config).load_all({"00"}).size() == 2);
  }

  SECTION("times.txt with another count") {
    write_small(root, "00", 5);
    auto lines = lines_of(root / "sequences" / "00" / "times.txt");
    lines.push_back("5.000000e-01");
    write_lines(root / "sequences" / "00" / "times.txt", lines);
    CHECK_THROWS_WITH(ds::KittiReader(config),
                      Contains("times.txt") && Contains("6 lines") && Contains("5 frames"));
  }

  SECTION("fewer than 3 frames") {
    write_small(root, "00", 2);
    CHECK_THROWS_WITH(ds::KittiReader(config), Contains("has 2 frames") && Contains("at least 3"));
  }

  SECTION("mixed image sizes are rejected when loading") {
    write_small(root, "00", 5);
    cv::Mat other(9, 16, CV_8UC3, cv::Scalar(1, 2, 3));
    REQUIRE(cv::imwrite((root / "sequences" / "00" / "image_2" / "000003.png").string(), other));
    const ds::KittiReader reader(config);  // construction only lists files
    CHECK_THROWS_WITH(reader.load("00", 2, false), Contains("000003.png' is 16x9") &&
                                                       Contains("000000.png' is 16x8") &&
                                                       Contains("one size"));
    CHECK(reader.load("00", 3, false).length() == 3);
    // A corrupt PNG.
    std::ofstream(root / "sequences" / "00" / "image_3" / "000001.png") << "not a png";
    CHECK_THROWS_WITH(reader.load("00", 3, false),
                      Contains("image_3/000001.png") && Contains("cannot decode"));
  }
}

TEST_CASE("kitti reader: the DPF layout adapter", "[kitti][data]") {
  dnd::testing::ScratchDir dir("kitti_dpf");
  const fs::path root = dir.path();
  const auto s = make_sequence(
      "00", 4, 150, 50, [](int64_t) { return 0.1; }, false);
  for (int c = 0; c < 2; ++c) {
    const fs::path folder = root / "00" / (c == 0 ? "image_2" : "image_3");
    fs::create_directories(folder);
    const auto& images = c == 0 ? s.images_2 : s.images_3;
    for (int64_t i = 0; i < 4; ++i) {
      const auto bgr = images[i].permute({1, 2, 0}).flip({2}).contiguous();
      const cv::Mat m(50, 150, CV_8UC3, bgr.data_ptr<uint8_t>());
      REQUIRE(cv::imwrite((folder / fmt::format("image{}_{:07d}.png", c + 1, i)).string(), m));
    }
  }
  {
    std::ofstream poses(root / "00_image1.txt");
    const auto p = s.poses.accessor<double, 2>();
    for (int64_t i = 0; i < 4; ++i) {
      for (int k = 0; k < 12; ++k) poses << (k ? " " : "") << fmt::format("{:.9e}", p[i][k]);
      poses << "\n";
    }
  }
  fs::create_directories(root / "01" / "image_2");  // a folder without a pose file is not a sequence
  dnd::KittiDataConfig config;
  config.dir = root.string();
  config.layout = "dpf";
  config.dt = 1.0;
  const ds::KittiReader reader(config);
  REQUIRE(reader.sequences() == std::vector<std::string>{"00"});
  CHECK(reader.frames("00") == 4);
  const auto trajectories = reader.load_all({"00"});
  REQUIRE(trajectories.size() == 4);
  CHECK(torch::equal(trajectories[0].frames, s.images_2.slice(0, 0, 3)));
  CHECK(torch::equal(trajectories[2].frames, s.images_3.slice(0, 0, 3)));
  CHECK(torch::equal(trajectories[2].state, trajectories[0].state));  // one pose file for both cameras
  REQUIRE(trajectories[0].length() == 2);
  CHECK(trajectories[0].state[0][0].item<double>() == Approx(1.0).epsilon(1e-6));  // x of frame 1
  CHECK(trajectories[0].state[1][4].item<double>() == Approx(0.1).epsilon(1e-5));  // omega, per frame
  CHECK(trajectories[0].state[0][3].item<double>() == Approx(1.0).epsilon(1e-5));  // v, per frame

  // The raw layout reader does not see it; the dpf reader names the dpf layout when nothing is there.
  config.layout = "raw";
  CHECK_THROWS_WITH(ds::KittiReader(config), Contains("sequences"));
  fs::remove(root / "00" / "image_2" / "image1_0000001.png");
  config.layout = "dpf";
  CHECK_THROWS_WITH(ds::KittiReader(config), Contains("gap") && Contains("index 0000001"));
}

TEST_CASE("kitti generator: deterministic, overwrite rules, and the reader recovers its motion",
          "[kitti][generator]") {
  dnd::testing::ScratchDir dir("kitti_gen");
  dnd::KittiGeneratorConfig g;
  g.frames = {8, 8};
  g.image_width = 96;
  g.image_height = 32;
  const auto a = ds::generate_kitti(g, 5, dir.file("a"), 2, false);
  CHECK(a.sequences == 2);
  CHECK(a.frames == 16);
  CHECK(a.bytes > 0);
  CHECK(a.seconds >= 0);
  ds::generate_kitti(g, 5, dir.file("b"), 1, false);  // one worker: the same bytes
  ds::generate_kitti(g, 6, dir.file("c"), 2, false);
  int64_t compared = 0;
  for (const auto& e : fs::recursive_directory_iterator(dir.file("a"))) {
    if (!e.is_regular_file()) continue;
    const auto rel = fs::relative(e.path(), dir.file("a"));
    INFO(rel.string());
    CHECK(bytes_of(e.path()) == bytes_of(fs::path(dir.file("b")) / rel));
    ++compared;
  }
  CHECK(compared == 2 * (2 * 8 + 1) + 2);  // per sequence 2 x 8 PNGs and times.txt, plus 2 pose files
  const fs::path png = fs::path("sequences") / "01" / "image_2" / "000003.png";
  CHECK(bytes_of(fs::path(dir.file("a")) / png) != bytes_of(fs::path(dir.file("c")) / png));
  CHECK_THROWS_WITH(ds::generate_kitti(g, 5, dir.file("a"), 2, false),
                    Contains("already holds KITTI data") && Contains("--overwrite"));
  g.frames = {5};
  ds::generate_kitti(g, 5, dir.file("a"), 2, true);  // replaces everything: only 00 remains
  CHECK_FALSE(fs::exists(fs::path(dir.file("a")) / "sequences" / "01"));

  // The reader takes the generated data unchanged; the motion is the generator's.
  g.frames = {40, 40};
  g.image_width = 150;
  g.image_height = 50;
  ds::generate_kitti(g, 11, dir.file("d"), 0, false);
  dnd::KittiDataConfig config;
  config.dir = dir.file("d");
  config.dt = g.dt;
  const ds::KittiReader reader(config);
  REQUIRE(reader.sequences() == std::vector<std::string>{"00", "01"});
  for (const auto& id : reader.sequences()) {
    const auto t = reader.load(id, 2, false);
    const auto right = reader.load(id, 3, false);
    REQUIRE(t.length() == 38);
    const auto st = t.state.to(torch::kFloat64);
    const auto v = st.select(1, 3), w = st.select(1, 4);
    CHECK(v.min().item<double>() >= g.speed_min - 1e-3);
    CHECK(v.max().item<double>() < g.speed_mean + 5 * g.speed_std);
    CHECK(w.abs().max().item<double>() < 6 * g.turn_rate_std);
    CHECK(v.std().item<double>() > 0);  // the speed process moves
    // Euler integration: the next pose is this one plus dt * v * (cos theta, sin theta).
    for (int64_t j = 0; j + 1 < t.length(); ++j) {
      const double th = st[j][2].item<double>(), step = g.dt * st[j][3].item<double>();
      CHECK(st[j + 1][0].item<double>() ==
            Approx(st[j][0].item<double>() + step * std::cos(th)).margin(2e-4));
      CHECK(st[j + 1][1].item<double>() ==
            Approx(st[j][1].item<double>() + step * std::sin(th)).margin(2e-4));
      CHECK(ds::wrap_angle(st[j + 1][2].item<double>() - th - g.dt * st[j][4].item<double>()) ==
            Approx(0).margin(1e-5));
    }
    // The images move, differ between the cameras and carry colour.
    const auto obs = t.observations(0, t.length());
    CHECK(obs.slice(1, 3, 6).abs().mean().item<double>() > 2.0);
    CHECK_FALSE(torch::equal(t.frames, right.frames));
    const auto f = t.frames[10].to(torch::kFloat64);
    CHECK((f[0] - f[1]).abs().mean().item<double>() > 2.0);
    CHECK((f[1] - f[2]).abs().mean().item<double>() > 2.0);
    CHECK(f.std().item<double>() > 10.0);
  }
}
