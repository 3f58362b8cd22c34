#include "datasets/disk_generator.h"

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>

#include "src/core/check.h"
#include "src/core/parallel.h"
#include "src/core/portable_rng.h"
#include "src/core/rng.h"

namespace dnd::datasets {

std::vector<std::pair<std::string, double>> manifest_generator_entries(const DiskGeneratorConfig& c) {
  return {{"distractors", static_cast<double>(c.distractors)},
          {"radius_min", c.radius_min},
          {"radius_max", c.radius_max},
          {"position_margin", c.position_margin},
          {"velocity_max", c.velocity_max},
          {"process_noise", c.process_noise},
          {"occlusion_pixels", static_cast<double>(c.occlusion_pixels)}};
}
namespace {

namespace fs = std::filesystem;

using Rng = PortableRng;

struct MovingDisk {
  double x, y, vx, vy, radius;
  uint8_t r, g, b;
};

uint8_t to_byte(double v) {
  return static_cast<uint8_t>(std::lround(std::clamp(v, 0.0, 1.0) * 255.0));
}

}  // namespace

int64_t draw_disks(const std::vector<DrawnDisk>& disks, int64_t size, uint8_t* frame) {
  std::fill(frame, frame + size * size * 3, uint8_t{0});
  std::vector<int32_t> owner(static_cast<size_t>(size * size), -1);
  for (size_t i = 0; i < disks.size(); ++i) {
    const auto& d = disks[i];
    const double r2 = d.radius * d.radius;
    const int64_t y0 = std::max<int64_t>(0, static_cast<int64_t>(std::floor(d.y - d.radius)));
    const int64_t y1 = std::min<int64_t>(size - 1, static_cast<int64_t>(std::ceil(d.y + d.radius)));
    const int64_t x0 = std::max<int64_t>(0, static_cast<int64_t>(std::floor(d.x - d.radius)));
    const int64_t x1 = std::min<int64_t>(size - 1, static_cast<int64_t>(std::ceil(d.x + d.radius)));
    for (int64_t py = y0; py <= y1; ++py) {
      for (int64_t px = x0; px <= x1; ++px) {
        const double dx = static_cast<double>(px) - d.x, dy = static_cast<double>(py) - d.y;
        if (dx * dx + dy * dy >= r2) continue;  // strictly inside, as skimage.draw.disk
        uint8_t* p = frame + (py * size + px) * 3;
        p[0] = d.r;
        p[1] = d.g;
        p[2] = d.b;
        owner[static_cast<size_t>(py * size + px)] = static_cast<int32_t>(i);
      }
    }
  }
  return std::count(owner.begin(), owner.end(), 0);
}

DiskSequence generate_disk_sequence(const DiskGeneratorConfig& c, uint64_t seed, const std::string& split,
                                    int64_t index) {
  Rng rng(derive_seed(seed, "disk/" + split, static_cast<uint64_t>(index)));
  const double size = static_cast<double>(c.image_size);
  const double lo = c.position_margin, hi = size - c.position_margin;
  std::vector<MovingDisk> disks;
  disks.reserve(static_cast<size_t>(c.distractors + 1));

  // The target: pure red, its start resampled until the noise-free path x + v t stays inside [r, S - r].
  MovingDisk target{0, 0, 0, 0, rng.uniform(c.radius_min, c.radius_max), 255, 0, 0};
  bool inside = false;
  for (int64_t attempt = 0; attempt < c.max_start_tries && !inside; ++attempt) {
    target.x = rng.uniform(lo, hi);
    target.y = rng.uniform(lo, hi);
    target.vx = rng.uniform(-c.velocity_max, c.velocity_max);
    target.vy = rng.uniform(-c.velocity_max, c.velocity_max);
    const double span = static_cast<double>(c.frames - 1);
    inside = true;
    for (const double end : {target.x + target.vx * span, target.y + target.vy * span}) {
      inside = inside && end >= target.radius && end <= size - target.radius;
    }
  }
  DND_CHECK(inside, "disk generator: no target start keeps the target in frame after ", c.max_start_tries,
            " tries; lower disk.generator.velocity_max or disk.generator.frames");
  disks.push_back(target);
  for (int64_t i = 0; i < c.distractors; ++i) {
    MovingDisk d{rng.uniform(lo, hi),
                 rng.uniform(lo, hi),
                 rng.uniform(-c.velocity_max, c.velocity_max),
                 rng.uniform(-c.velocity_max, c.velocity_max),
                 rng.uniform(c.radius_min, c.radius_max),
                 0,
                 0,
                 0};
    do {  // any colour but the target's pure red
      d.r = to_byte(rng.uniform());
      d.g = to_byte(rng.uniform());
      d.b = to_byte(rng.uniform());
    } while (d.r == 255 && d.g == 0 && d.b == 0);
    disks.push_back(d);
  }

  DiskSequence seq;
  seq.image_size = c.image_size;
  const int64_t frame_bytes = c.image_size * c.image_size * 3;
  seq.pixels.resize(static_cast<size_t>(frame_bytes * c.frames));
  seq.labels.resize(static_cast<size_t>(c.frames));
  std::vector<DrawnDisk> drawn(disks.size());
  for (int64_t t = 0; t < c.frames; ++t) {
    if (t > 0) {
      for (auto& d : disks) {
        d.x += d.vx + c.process_noise * rng.normal();
        d.y += d.vy + c.process_noise * rng.normal();
      }
    }
    for (size_t i = 0; i < disks.size(); ++i) {
      drawn[i] = {disks[i].x, disks[i].y, disks[i].radius, disks[i].r, disks[i].g, disks[i].b};
    }
    const int64_t visible = draw_disks(drawn, c.image_size, seq.pixels.data() + t * frame_bytes);
    seq.labels[static_cast<size_t>(t)] = {disks[0].x,  disks[0].y, disks[0].vx,
                                          disks[0].vy, visible,    visible < c.occlusion_pixels};
  }
  return seq;
}

namespace {

void write_sequence(const DiskSequence& seq, const fs::path& folder) {
  fs::create_directories(folder);
  const int s = static_cast<int>(seq.image_size);
  const int frames = static_cast<int>(seq.labels.size());
  // Frames side by side: row y of the strip is row y of frame 0, then row y of frame 1, ...
  cv::Mat strip(s, s * frames, CV_8UC3);
  for (int t = 0; t < frames; ++t) {
    const uint8_t* src = seq.pixels.data() + static_cast<size_t>(t) * s * s * 3;
    for (int y = 0; y < s; ++y) {
      uint8_t* dst = strip.ptr<uint8_t>(y) + t * s * 3;
      for (int x = 0; x < s; ++x) {  // RGB -> OpenCV's BGR
        dst[x * 3 + 0] = src[(y * s + x) * 3 + 2];
        dst[x * 3 + 1] = src[(y * s + x) * 3 + 1];
        dst[x * 3 + 2] = src[(y * s + x) * 3 + 0];
      }
    }
  }
  const fs::path png = folder / "frames.png";
  DND_CHECK(cv::imwrite(png.string(), strip, {cv::IMWRITE_PNG_COMPRESSION, 1}), "cannot write '",
            png.string(), "': check that the folder is writable and the disk not full");
  std::ofstream csv(folder / "labels.csv");
  csv << "t,x,y,vx,vy,visible,occluded\n";
  for (int t = 0; t < frames; ++t) {
    const auto& l = seq.labels[static_cast<size_t>(t)];
    csv << fmt::format("{},{:.6f},{:.6f},{:.6f},{:.6f},{},{}\n", t, l.x, l.y, l.vx, l.vy, l.visible,
                       l.occluded ? 1 : 0);
  }
  DND_CHECK(csv, "cannot write labels into '", folder.string(), "'");
}

}  // namespace

DiskSplitSummary generate_disk_split(const DiskGeneratorConfig& c, uint64_t seed, const std::string& dir,
                                     const std::string& split, int64_t count, int64_t threads,
                                     bool overwrite) {
  const auto t0 = std::chrono::steady_clock::now();
  const fs::path root = fs::path(dir) / split;
  if (fs::exists(root)) {
    DND_CHECK(overwrite, "'", root.string(),
              "' already exists: pass --overwrite to replace it, or choose another folder");
    fs::remove_all(root);
  }
  fs::create_directories(root);
  std::atomic<int64_t> occluded{0};
  parallel_for_index(count, threads, [&](int64_t i) {
    const DiskSequence seq = generate_disk_sequence(c, seed, split, i);
    for (const auto& l : seq.labels) occluded += l.occluded ? 1 : 0;
    write_sequence(seq, root / fmt::format("seq_{:05d}", i));
  });

  DiskSplitSummary summary;
  summary.sequences = count;
  summary.frames = count * c.frames;
  summary.occluded_frames = occluded;
  std::ofstream manifest(root / "manifest.yaml");
  manifest << "# written by dnd generate-disks; read by the disk dataset\n"
           << "format_version: " << kDiskFormatVersion << "\n"
           << "split: " << split << "\n"
           << "seed: " << seed << "\n"
           << "sequences: " << count << "\n"
           << "frames: " << c.frames << "\n"
           << "image_size: " << c.image_size << "\n"
           << fmt::format("occluded_fraction: {:.6f}\n", summary.occluded_fraction()) << "generator:\n";
  for (const auto& [name, value] : manifest_generator_entries(c))
    manifest << fmt::format("  {}: {}\n", name, value);
  DND_CHECK(manifest, "cannot write '", (root / "manifest.yaml").string(), "'");
  manifest.close();
  for (const auto& entry : fs::recursive_directory_iterator(root)) {
    if (entry.is_regular_file()) summary.bytes += static_cast<int64_t>(entry.file_size());
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return summary;
}

std::vector<std::pair<std::string, DiskSplitSummary>> generate_disk_splits(const DiskGeneratorConfig& config,
                                                                           uint64_t seed,
                                                                           const std::string& dir,
                                                                           const std::string& which,
                                                                           int64_t threads, bool overwrite) {
  std::vector<std::pair<std::string, DiskSplitSummary>> written;
  for (const std::string split : {"train", "val", "test"}) {
    if (which != "all" && which != split) continue;
    const int64_t count = split == "train" ? config.train_sequences
                          : split == "val" ? config.validation_sequences
                                           : config.test_sequences;
    if (split == "val" && count == 0) {
      DND_CHECK(which != "val", "split val: disk.generator.validation_sequences is 0");
      continue;
    }
    written.emplace_back(split, generate_disk_split(config, seed, dir, split, count, threads, overwrite));
  }
  return written;
}

}  // namespace dnd::datasets
