// KittiReader (datasets/kitti_dataset.h): the raw and DPF layouts, their checks and the frame cache.
#include "datasets/kitti_dataset.h"

#include <ATen/Parallel.h>
#include <fmt/format.h>
#include <torch/torch.h>
#include <unistd.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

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
#include "src/core/fnv.h"

namespace dnd::datasets {
namespace {

namespace fs = std::filesystem;

constexpr char kCacheMagic[8] = {'D', 'N', 'D', 'K', 'C', '0', '0', '2'};  // 002: a checksum follows the frames

const char* kGenerateHint = "regenerate it with `dnd generate-kitti CONFIG --overwrite`, or fix the file";


// The frame index of an image name: "%06d.png" (raw) or "<prefix>_%07d.png" (dpf); -1 when the name has
// another form.
int64_t frame_index(const std::string& name, bool dpf) {
  if (name.size() < 5 || name.substr(name.size() - 4) != ".png") return -1;
  std::string stem = name.substr(0, name.size() - 4);
  size_t digits = 6;
  if (dpf) {
    const size_t underscore = stem.rfind('_');
    if (underscore == std::string::npos) return -1;
    stem = stem.substr(underscore + 1);
    digits = 7;
  }
  if (stem.size() != digits) return -1;
  for (char ch : stem) {
    if (!std::isdigit(static_cast<unsigned char>(ch))) return -1;
  }
  return std::stoll(stem);
}

// The PNGs of one camera folder in frame order, checked for a consecutive numbering (from 0 in the raw
// layout; from the first index in the dpf layout, whose sequence 08 may start elsewhere).
std::vector<std::string> list_frames(const fs::path& folder, bool dpf) {
  DND_CHECK(fs::is_directory(folder), "KITTI folder '", folder.string(), "' is missing: ", kGenerateHint);
  std::map<int64_t, std::string> by_index;
  for (const auto& entry : fs::directory_iterator(folder)) {
    if (!entry.is_regular_file()) continue;
    const std::string name = entry.path().filename().string();
    if (name.size() < 4 || name.substr(name.size() - 4) != ".png") continue;  // other files are ignored
    const int64_t index = frame_index(name, dpf);
    DND_CHECK(index >= 0, "KITTI image '", entry.path().string(), "' is not named ",
              dpf ? "<prefix>_%07d.png" : "%06d.png", ": rename it or remove it from the folder");
    const auto [it, inserted] = by_index.emplace(index, entry.path().string());
    DND_CHECK(inserted, "KITTI images '", it->second, "' and '", entry.path().string(),
              "' have the same frame index ", index, ": remove one of them");
  }
  std::vector<std::string> paths;
  paths.reserve(by_index.size());
  const int64_t first = dpf && !by_index.empty() ? by_index.begin()->first : 0;
  int64_t expected = first;
  for (const auto& [index, path] : by_index) {
    DND_CHECK(index == expected, "KITTI image folder '", folder.string(), "' has a gap in its frame names: ",
              dpf ? fmt::format("index {:07d}", expected) : fmt::format("{:06d}.png", expected),
              " is missing (the next file is '", fs::path(path).filename().string(),
              "'); frames must be numbered consecutively", dpf ? "" : " from 000000", ": ", kGenerateHint);
    paths.push_back(path);
    ++expected;
  }
  return paths;
}

// The lines of a text file, trailing empty lines dropped.
std::vector<std::string> read_lines(const fs::path& file) {
  std::ifstream in(file);
  DND_CHECK(in, "cannot read '", file.string(), "': check that it exists and is readable");
  std::vector<std::string> lines;
  for (std::string line; std::getline(in, line);) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    lines.push_back(line);
  }
  while (!lines.empty() && lines.back().find_first_not_of(" \t") == std::string::npos) lines.pop_back();
  return lines;
}

// The finite numbers of one line; an error naming file and line on anything else.
std::vector<double> parse_numbers(const std::string& line, const fs::path& file, size_t line_number) {
  std::vector<double> values;
  const char* p = line.c_str();
  while (true) {
    while (*p == ' ' || *p == '\t' || *p == ',') ++p;
    if (*p == '\0') break;
    char* end = nullptr;
    const double v = std::strtod(p, &end);
    DND_CHECK(end != p, "'", file.string(), "' line ", line_number, ": '", line,
              "' is not a list of numbers; ", kGenerateHint);
    DND_CHECK(std::isfinite(v), "'", file.string(), "' line ", line_number, " holds a non-finite value (",
              std::string(p, static_cast<const char*>(end)), "): ", kGenerateHint);
    values.push_back(v);
    p = end;
  }
  return values;
}

torch::Tensor read_poses(const fs::path& file) {
  const auto lines = read_lines(file);
  auto poses = torch::empty({static_cast<int64_t>(lines.size()), 12}, torch::kFloat64);
  auto acc = poses.accessor<double, 2>();
  for (size_t i = 0; i < lines.size(); ++i) {
    const auto values = parse_numbers(lines[i], file, i + 1);
    DND_CHECK(values.size() == 12, "'", file.string(), "' line ", i + 1, " has ", values.size(),
              " numbers, a pose line needs 12 (row-major 3x4 [R|t]): ", kGenerateHint);
    for (size_t k = 0; k < 12; ++k) acc[static_cast<int64_t>(i)][static_cast<int64_t>(k)] = values[k];
  }
  return poses;
}

int64_t count_times(const fs::path& file) {
  const auto lines = read_lines(file);
  for (size_t i = 0; i < lines.size(); ++i) {
    const auto values = parse_numbers(lines[i], file, i + 1);
    DND_CHECK(values.size() == 1, "'", file.string(), "' line ", i + 1, " has ", values.size(),
              " numbers, a times line needs 1 (seconds): ", kGenerateHint);
  }
  return static_cast<int64_t>(lines.size());
}

// The cache key continued by `s` and a separator, so that "ab"+"c" differs from "a"+"bc".
uint64_t fnv1a(uint64_t h, const std::string& s) {
  return (fnv1a64(s.data(), s.size(), h) ^ 0xffu) * kFnvPrime;
}

int interpolation_flag(const std::string& name) {
  if (name == "area") return cv::INTER_AREA;
  if (name == "linear") return cv::INTER_LINEAR;
  if (name == "nearest") return cv::INTER_NEAREST;
  throw Error("kitti.data.interpolation '" + name + "' is not one of area, linear, nearest");
}

// Decodes one PNG to RGB CHW bytes of size height x width at `out` (3 * height * width bytes); returns the
// size of the file's image (W, H) so that the caller can check it.
cv::Size decode_into(const std::string& path, int height, int width, int interpolation, uint8_t* out) {
  const cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
  DND_CHECK(!bgr.empty(), "cannot decode KITTI image '", path, "' (missing or corrupt): ", kGenerateHint);
  cv::Mat sized = bgr;
  if (bgr.rows != height || bgr.cols != width) {
    cv::resize(bgr, sized, cv::Size(width, height), 0, 0, interpolation);
  }
  const int64_t plane = static_cast<int64_t>(height) * width;
  for (int y = 0; y < height; ++y) {
    const uint8_t* row = sized.ptr<uint8_t>(y);
    for (int x = 0; x < width; ++x) {
      const int64_t at = static_cast<int64_t>(y) * width + x;
      out[at] = row[3 * x + 2];  // OpenCV's BGR -> RGB planes
      out[plane + at] = row[3 * x + 1];
      out[2 * plane + at] = row[3 * x + 0];
    }
  }
  return bgr.size();
}

std::string size_text(const cv::Size& s) {
  return fmt::format("{}x{} (WxH)", s.width, s.height);
}

}  // namespace

bool is_kitti_sequence_id(const std::string& name) {
  return name.size() == 2 && std::isdigit(static_cast<unsigned char>(name[0])) &&
         std::isdigit(static_cast<unsigned char>(name[1]));
}

// --- reader -----------------------------------------------------------------------------------------

KittiReader::KittiReader(const KittiDataConfig& config) : config_(config) {
  const bool dpf = config.layout == KittiLayout::kDpf;
  const fs::path root(config.dir);
  const fs::path seq_root = dpf ? root : root / "sequences";
  DND_CHECK(fs::is_directory(seq_root), "no KITTI data at '", seq_root.string(),
            "': generate synthetic sequences with `dnd generate-kitti CONFIG`, or set kitti.data.dir (and "
            "kitti.data.layout) to the dataset");
  std::vector<std::string> ids;
  for (const auto& entry : fs::directory_iterator(seq_root)) {
    const std::string name = entry.path().filename().string();
    if (entry.is_directory() && is_kitti_sequence_id(name)) ids.push_back(name);
  }
  std::sort(ids.begin(), ids.end());
  for (const auto& id : ids) {
    SequenceFiles f;
    f.id = id;
    const fs::path folder = seq_root / id;
    f.pose_file = (dpf ? root / (id + "_image1.txt") : root / "poses" / (id + ".txt")).string();
    if (!fs::exists(f.pose_file)) continue;  // e.g. KITTI's test sequences 11-21 have no poses
    f.images_2 = list_frames(folder / "image_2", dpf);
    if (config.both_cameras || fs::exists(folder / "image_3"))
      f.images_3 = list_frames(folder / "image_3", dpf);
    f.poses = read_poses(f.pose_file);
    const int64_t n = static_cast<int64_t>(f.images_2.size());
    if (!f.images_3.empty() || config.both_cameras) {
      DND_CHECK(static_cast<int64_t>(f.images_3.size()) == n, "KITTI sequence ", id, ": ",
                (folder / "image_2").string(), " has ", n, " images but ", (folder / "image_3").string(),
                " has ", f.images_3.size(), "; both cameras need the same frames: ", kGenerateHint);
    }
    DND_CHECK(f.poses.size(0) == n, "KITTI sequence ", id, ": '", f.pose_file, "' has ", f.poses.size(0),
              " pose lines but ", (folder / "image_2").string(), " has ", n,
              " images; every frame needs exactly one pose line: ", kGenerateHint);
    const fs::path times = folder / "times.txt";
    if (!dpf && fs::exists(times)) {
      const int64_t t = count_times(times);
      DND_CHECK(t == n, "KITTI sequence ", id, ": '", times.string(), "' has ", t,
                " lines but the sequence has ", n, " frames: fix or delete times.txt (it is optional)");
    }
    DND_CHECK(n >= 3, "KITTI sequence ", id, " in '", folder.string(), "' has ", n,
              " frames; at least 3 are needed (a difference image and a forward velocity): add frames or "
              "remove the sequence");
    sequences_.push_back(id);
    files_.push_back(std::move(f));
  }
  DND_CHECK(!sequences_.empty(), "no KITTI sequences under '", seq_root.string(), "' (a sequence needs ",
            dpf ? "NN/image_2 and NN_image1.txt" : "sequences/NN/image_2 and poses/NN.txt",
            "): generate them with `dnd generate-kitti CONFIG` or fix kitti.data.dir / kitti.data.layout");
}

const KittiReader::SequenceFiles& KittiReader::files(const std::string& sequence) const {
  for (const auto& f : files_) {
    if (f.id == sequence) return f;
  }
  std::string present;
  for (const auto& s : sequences_) present += (present.empty() ? "" : ", ") + s;
  throw Error(
      fmt::format("KITTI sequence '{}' is not in '{}' (present: {}): check kitti.data.dir and the "
                  "fold settings",
                  sequence, config_.dir, present));
}

int64_t KittiReader::frames(const std::string& sequence) const {
  return files(sequence).poses.size(0);
}

torch::Tensor KittiReader::load_frames(const SequenceFiles& f, int64_t camera) const {
  const auto& paths = camera == 2 ? f.images_2 : f.images_3;
  DND_CHECK(!paths.empty(), "KITTI sequence ", f.id, " has no image_", camera, " folder");
  const int height = static_cast<int>(config_.image_height), width = static_cast<int>(config_.image_width);
  const int64_t kept = static_cast<int64_t>(paths.size()) - 1;  // frame N-1 has no forward velocity
  const int64_t frame_bytes = 3LL * height * width;

  // Cache key: every setting that changes the bytes, and each file's path, size and modification time.
  fs::path cache_file;
  if (!config_.cache_dir.empty()) {
    uint64_t h = 1469598103934665603ull;
    h = fnv1a(h, fmt::format("v1 {}x{} {} cam{}", height, width, config_.interpolation, camera));
    for (const auto& p : paths) {
      std::error_code ec;
      const auto size = fs::file_size(p, ec);
      const auto mtime = fs::last_write_time(p, ec).time_since_epoch().count();
      h = fnv1a(h, fmt::format("{} {} {}", p, size, static_cast<long long>(mtime)));
    }
    cache_file = fs::path(config_.cache_dir) / fmt::format("kitti_{}_image_{}_{:016x}.bin", f.id, camera, h);
    std::ifstream in(cache_file, std::ios::binary);
    if (in) {
      char magic[8];
      int64_t dims[3] = {0, 0, 0};
      in.read(magic, 8);
      in.read(reinterpret_cast<char*>(dims), sizeof(dims));
      if (in && std::equal(magic, magic + 8, kCacheMagic) && dims[0] == kept && dims[1] == height &&
          dims[2] == width) {
        auto frames = torch::empty({kept, 3, height, width}, torch::kUInt8);
        in.read(reinterpret_cast<char*>(frames.data_ptr<uint8_t>()), kept * frame_bytes);
        uint64_t stored = 0;
        in.read(reinterpret_cast<char*>(&stored), sizeof(stored));
        if (in && stored == fnv1a64(frames.data_ptr<uint8_t>(), static_cast<size_t>(kept * frame_bytes))) return frames;
        if (in) {
          std::fprintf(stderr, "note: the frame cache '%s' does not match its checksum (changed on disk); "
                               "rebuilding it from the images\n", cache_file.c_str());
        }
      }
    }  // a missing, stale, truncated or corrupt cache file is rebuilt below
  }

  const int interpolation = interpolation_flag(config_.interpolation);
  auto frames = torch::empty({kept, 3, height, width}, torch::kUInt8);
  uint8_t* out = frames.data_ptr<uint8_t>();
  const cv::Size first_size = decode_into(paths[0], height, width, interpolation, out);
  at::parallel_for(1, static_cast<int64_t>(paths.size()), 8, [&](int64_t begin, int64_t end) {
    std::vector<uint8_t> last(static_cast<size_t>(frame_bytes));  // this thread's
    for (int64_t i = begin; i < end; ++i) {
      uint8_t* dst = i < kept ? out + i * frame_bytes : last.data();
      const cv::Size s = decode_into(paths[static_cast<size_t>(i)], height, width, interpolation, dst);
      DND_CHECK(s == first_size, "KITTI sequence ", f.id, ": '", paths[static_cast<size_t>(i)], "' is ",
                size_text(s), " but '", paths[0], "' is ", size_text(first_size),
                "; all images of a sequence must have one size: re-export the sequence");
    }
  });

  if (!cache_file.empty()) {  // written under a temporary name first, so a reader never sees half a file
    std::error_code ec;
    fs::create_directories(cache_file.parent_path(), ec);
    const fs::path tmp = fmt::format("{}.tmp{}", cache_file.string(), ::getpid());
    std::ofstream outf(tmp, std::ios::binary);
    const int64_t dims[3] = {kept, height, width};
    outf.write(kCacheMagic, 8);
    outf.write(reinterpret_cast<const char*>(dims), sizeof(dims));
    outf.write(reinterpret_cast<const char*>(out), kept * frame_bytes);
    const uint64_t checksum = fnv1a64(out, static_cast<size_t>(kept * frame_bytes));
    outf.write(reinterpret_cast<const char*>(&checksum), sizeof(checksum));
    outf.close();
    if (outf) {
      fs::rename(tmp, cache_file, ec);
    } else {
      fs::remove(tmp, ec);  // the cache is an optimisation: a full disk only costs speed
    }
  }
  return frames;
}

KittiTrajectory KittiReader::load(const std::string& sequence, int64_t camera, bool mirrored) const {
  DND_CHECK(camera == 2 || camera == 3, "KittiReader::load: camera must be 2 or 3, got ", camera);
  const SequenceFiles& f = files(sequence);
  KittiTrajectory t;
  t.sequence = sequence;
  t.camera = camera;
  t.frames = load_frames(f, camera);
  // poses_to_states gives N - 1 rows (frame i and its motion i -> i+1); sample j is frame j + 1.
  t.state = poses_to_states(f.poses, config_.dt).slice(0, 1).to(torch::kFloat32).contiguous();
  // Finite poses can still give infinite states (positions near the float range, a step beyond it).
  DND_CHECK(torch::isfinite(t.state).all().item<bool>(), "'", f.pose_file,
            "' gives non-finite states (positions or steps beyond the float range): ", kGenerateHint);
  return mirrored ? mirror(t) : t;
}

std::vector<KittiTrajectory> KittiReader::load_all(const std::vector<std::string>& sequences) const {
  std::vector<KittiTrajectory> out;
  for (const auto& s : sequences) {
    for (int64_t camera : {int64_t{2}, int64_t{3}}) {
      if (camera == 3 && !config_.both_cameras) continue;
      KittiTrajectory t = load(s, camera, false);
      out.push_back(t);
      if (config_.mirror) out.push_back(mirror(t));
    }
  }
  return out;
}

}  // namespace dnd::datasets
