// KITTI folds, windows and statistics, and the synthetic generator.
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

TEST_CASE("kitti generator: the hard cases do what their fields say", "[kitti][data]") {
  dnd::KittiGeneratorConfig clean;
  clean.frames = {30};
  clean.image_width = 96;
  clean.image_height = 32;
  const auto base = ds::render_kitti_sequence(clean, 7, 0);
  const auto as_double = [](const torch::Tensor& t) { return t.to(torch::kFloat64); };
  // Every option leaves the path (and so the poses) as it was.
  const auto with = [&](auto&& set) {
    auto c = clean;
    set(c);
    c.validate();
    const auto s = ds::render_kitti_sequence(c, 7, 0);
    REQUIRE(torch::equal(s.poses, base.poses));
    return s;
  };
  SECTION("all off: the clean set, no frame marked") {
    CHECK_FALSE(base.dropped.any().item<bool>());
    CHECK_FALSE(base.featureless.any().item<bool>());
    CHECK(base.occluded_fraction.abs().max().item<double>() == 0.0);
    CHECK(torch::equal(base.gain, torch::ones_like(base.gain)));
  }
  SECTION("pixel noise has the stated std") {
    const auto s = with([](dnd::KittiGeneratorConfig& c) { c.pixel_noise_std = 6.0; });
    const auto d = as_double(s.image_2) - as_double(base.image_2);
    // Clean values within 20 grey levels of 0 or 255 would clip the noise: only the others count.
    const auto clean_values = as_double(base.image_2);
    const auto inner = (clean_values > 20).logical_and(clean_values < 235);
    const auto kept = d.masked_select(inner);
    REQUIRE(kept.numel() > 10000);
    CHECK(kept.mean().item<double>() == Approx(0.0).margin(0.05));
    // Rounding to integers adds 1/12 grey level^2 of variance.
    CHECK(kept.std().item<double>() == Approx(std::sqrt(36.0 + 1.0 / 12.0)).epsilon(0.02));
  }
  SECTION("a dropped frame is the previous image again: its difference image is zero while the car moves") {
    const auto s = with([](dnd::KittiGeneratorConfig& c) {
      c.drop_rate = 0.2;
      c.drop_burst_max = 3;
    });
    const int64_t n = s.dropped.sum().item<int64_t>();
    CHECK(n >= 2);
    CHECK(n <= 20);
    for (int64_t i = 1; i < 30; ++i) {
      INFO("frame " << i);
      const bool dropped = s.dropped[i].item<bool>();
      CHECK(torch::equal(s.image_2[i], s.image_2[i - 1]) == dropped);
      CHECK(torch::equal(s.image_3[i], s.image_3[i - 1]) == dropped);
      if (!dropped) CHECK(torch::equal(s.image_2[i], base.image_2[i]));  // the rest are the clean frames
    }
    // Bursts are at most drop_burst_max long.
    int64_t run = 0, longest = 0;
    for (int64_t i = 0; i < 30; ++i) longest = std::max(longest, run = s.dropped[i].item<bool>() ? run + 1 : 0);
    CHECK(longest <= 3);
  }
  SECTION("an occluder covers the stated fraction of the image for occluder_frames frames") {
    const auto s = with([](dnd::KittiGeneratorConfig& c) {
      c.occluder_rate = 0.1;
      c.occluder_frames = 4;
      c.occluder_fraction = 0.25;
    });
    int64_t occluded = 0;
    for (int64_t i = 0; i < 30; ++i) {
      const double fraction = s.occluded_fraction[i].item<double>();
      const auto changed = (s.image_2[i] != base.image_2[i]).any(0);  // (H, W)
      if (fraction == 0) {
        CHECK_FALSE(changed.any().item<bool>());
        continue;
      }
      ++occluded;
      CHECK(fraction == Approx(24.0 / 96.0));
      // A flat block of full height: 24 columns of one colour per channel.
      const auto columns = (s.image_2[i] != base.image_2[i]).any(0).any(0);  // (W,)
      CHECK(columns.sum().item<int64_t>() <= 24);
      const auto block = s.image_2[i].index_select(2, columns.nonzero().view(-1));
      for (int64_t ch = 0; ch < 3; ++ch) CHECK(block[ch].min().item<int64_t>() == block[ch].max().item<int64_t>());
      CHECK(columns.sum().item<int64_t>() >= 20);  // a few columns may match the block's colour by chance
    }
    CHECK(occluded >= 4);
    CHECK(occluded % 4 == 0);  // whole episodes (none cut at the end on this seed)
  }
  SECTION("a texture-poor stretch leaves the ground uniform along each row") {
    const auto s = with([](dnd::KittiGeneratorConfig& c) {
      c.featureless_rate = 0.1;
      c.featureless_frames = 5;
    });
    REQUIRE(s.featureless.any().item<bool>());
    const int64_t bottom = 31;  // the nearest ground row: no fog, no posts that far down at this size
    for (int64_t i = 0; i < 30; ++i) {
      const auto row = as_double(s.image_2[i].select(1, bottom));  // (3, W)
      const auto clean_row = as_double(base.image_2[i].select(1, bottom));
      if (s.featureless[i].item<bool>()) {
        // The ground's pixels are those that changed (posts are drawn over it as before).
        const auto ground = (row != clean_row).any(0);
        REQUIRE(ground.sum().item<int64_t>() > 48);
        // Their interquartile range (robust to a post's blended edge): about 0 on the uniform road, grey levels
        // on the textured one.
        const auto iqr = [&](const torch::Tensor& values) {
          const auto v = values.masked_select(ground);
          return (v.quantile(0.75) - v.quantile(0.25)).item<double>();
        };
        for (int64_t ch = 0; ch < 3; ++ch) {
          INFO("channel " << ch << ": IQR " << iqr(row[ch]) << " against " << iqr(clean_row[ch]) << " textured");
          CHECK(iqr(row[ch]) <= 2.0);
          CHECK(iqr(clean_row[ch]) >= 10.0);
        }
      } else {
        CHECK(torch::equal(s.image_2[i], base.image_2[i]));
      }
    }
  }
  SECTION("flicker scales every intensity by the frame's gain; motion blur smooths along the motion") {
    const auto s = with([](dnd::KittiGeneratorConfig& c) { c.flicker_std = 0.2; });
    const auto gains = s.gain;
    CHECK(gains.std().item<double>() > 0.05);
    for (int64_t i = 0; i < 30; i += 7) {
      const double g = gains[i].item<double>();
      const auto expected = (as_double(base.image_2[i]) * g).clamp(0, 255);
      // The clean byte was rounded before the gain (0.5 g), the flickered one after (0.5).
      CHECK((as_double(s.image_2[i]) - expected).abs().max().item<double>() <= 0.5 + 0.5 * g + 1e-9);
    }
    const auto b = with([](dnd::KittiGeneratorConfig& c) {
      c.motion_blur_exposure = 0.1;
      c.motion_blur_samples = 6;
    });
    // The near ground streams past fastest: its vertical detail is smoothed, the sky's is not.
    const auto vertical_detail = [&](const torch::Tensor& frames, int64_t top, int64_t bottom_row) {
      const auto f = as_double(frames.slice(2, top, bottom_row));
      return (f.slice(2, 1) - f.slice(2, 0, -1)).abs().mean().item<double>();
    };
    CHECK(vertical_detail(b.image_2, 24, 32) < 0.8 * vertical_detail(base.image_2, 24, 32));
    CHECK_FALSE(torch::equal(b.image_2, base.image_2));
  }
  SECTION("bad values name the field") {
    auto c = clean;
    c.motion_blur_exposure = 0.5;  // more than dt
    CHECK_THROWS_WITH(c.validate(), Contains("kitti.generator.motion_blur_exposure"));
    c = clean;
    c.drop_rate = 1.5;
    CHECK_THROWS_WITH(c.validate(), Contains("kitti.generator.drop_rate"));
    c = clean;
    c.occluder_fraction = 0;
    CHECK_THROWS_WITH(c.validate(), Contains("kitti.generator.occluder_fraction"));
  }
}
