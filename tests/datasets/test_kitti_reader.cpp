// The KITTI reader on the raw-layout fixture: states, alignment, mirror, resize, errors, the DPF layout.
#include "tests/datasets/kitti_fixture.h"

#include <torch/torch.h>

#include <filesystem>

#include "datasets/kitti_dataset.h"
#include "datasets/kitti_generator.h"
#include "src/core/config.h"

namespace ds = dnd::datasets;
namespace fs = std::filesystem;
using Catch::Contains;
using namespace kitti_fixture;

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
  config.layout = dnd::KittiLayout::kDpf;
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
  config.layout = dnd::KittiLayout::kRaw;
  CHECK_THROWS_WITH(ds::KittiReader(config), Contains("sequences"));
  fs::remove(root / "00" / "image_2" / "image1_0000001.png");
  config.layout = dnd::KittiLayout::kDpf;
  CHECK_THROWS_WITH(ds::KittiReader(config), Contains("gap") && Contains("index 0000001"));
}
