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

namespace dnd::datasets {
namespace {

namespace fs = std::filesystem;

constexpr double kPi = 3.14159265358979323846;
constexpr double kStdFloor = 1e-6;
constexpr char kCacheMagic[8] = {'D', 'N', 'D', 'K', 'C', '0', '0', '1'};

const char* kGenerateHint = "regenerate it with `dnd generate-kitti CONFIG --overwrite`, or fix the file";

bool is_two_digits(const std::string& s) {
  return s.size() == 2 && std::isdigit(static_cast<unsigned char>(s[0])) &&
         std::isdigit(static_cast<unsigned char>(s[1]));
}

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

uint64_t fnv1a(uint64_t h, const std::string& s) {
  for (unsigned char ch : s) h = (h ^ ch) * 1099511628211ull;
  return (h ^ 0xffu) * 1099511628211ull;  // a separator, so that "ab"+"c" differs from "a"+"bc"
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

torch::Tensor as_tensor(const std::vector<double>& v, const torch::Tensor& like) {
  return torch::tensor(v, torch::TensorOptions().dtype(torch::kFloat64))
      .to(like.device(), like.scalar_type());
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

// --- reader -----------------------------------------------------------------------------------------

KittiReader::KittiReader(const KittiDataConfig& config) : config_(config) {
  const bool dpf = config.layout == "dpf";
  DND_CHECK(config.layout == "raw" || dpf, "kitti.data.layout must be raw or dpf, got '", config.layout, "'");
  const fs::path root(config.dir);
  const fs::path seq_root = dpf ? root : root / "sequences";
  DND_CHECK(fs::is_directory(seq_root), "no KITTI data at '", seq_root.string(),
            "': generate synthetic sequences with `dnd generate-kitti CONFIG`, or set kitti.data.dir (and "
            "kitti.data.layout) to the dataset");
  std::vector<std::string> ids;
  for (const auto& entry : fs::directory_iterator(seq_root)) {
    const std::string name = entry.path().filename().string();
    if (entry.is_directory() && is_two_digits(name)) ids.push_back(name);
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
        if (in) return frames;
      }
    }  // a missing, stale or truncated cache file is rebuilt below
  }

  const int interpolation = interpolation_flag(config_.interpolation);
  auto frames = torch::empty({kept, 3, height, width}, torch::kUInt8);
  uint8_t* out = frames.data_ptr<uint8_t>();
  std::vector<uint8_t> last(static_cast<size_t>(frame_bytes));
  const cv::Size first_size = decode_into(paths[0], height, width, interpolation, out);
  at::parallel_for(1, static_cast<int64_t>(paths.size()), 8, [&](int64_t begin, int64_t end) {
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

// --- folds and windows ------------------------------------------------------------------------------

int64_t kitti_fold_count(const std::string& scheme) {
  if (scheme == "kitti10") return 10;
  if (scheme == "kitti11") return 11;
  throw Error("KITTI fold scheme '" + scheme + "' is unknown: use kitti10 or kitti11 (kitti.data.folds)");
}

KittiFold kitti_fold(const std::string& scheme, int64_t index) {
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
  fold.test = ids[static_cast<size_t>(index)];
  for (const auto& id : ids) {
    if (id != fold.test) fold.train.push_back(id);
  }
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

torch::Tensor KittiStats::normalize_observations(const torch::Tensor& obs) const {
  DND_CHECK(obs.dim() == 4 && obs.size(1) == 6, "KittiStats: observations must be (B, 6, H, W), got ",
            obs.sizes());
  std::vector<double> mean = image_mean, std_dev = image_std;
  mean.insert(mean.end(), diff_mean.begin(), diff_mean.end());
  std_dev.insert(std_dev.end(), diff_std.begin(), diff_std.end());
  DND_CHECK(mean.size() == 6 && std_dev.size() == 6, "KittiStats: image/diff statistics are not set");
  const auto x = obs.to(torch::kFloat32);
  return (x - as_tensor(mean, x).view({1, 6, 1, 1})) / as_tensor(std_dev, x).view({1, 6, 1, 1});
}

torch::Tensor KittiStats::normalize_state(const torch::Tensor& state) const {
  DND_CHECK(state.dim() >= 1 && state.size(-1) == kKittiStateDim, "KittiStats: states must be (..., 5), got ",
            state.sizes());
  DND_CHECK(state_mean.size() == 5 && state_std.size() == 5, "KittiStats: state statistics are not set");
  return (state - as_tensor(state_mean, state)) / as_tensor(state_std, state);
}

torch::Tensor KittiStats::denormalize_state(const torch::Tensor& state) const {
  DND_CHECK(state.dim() >= 1 && state.size(-1) == kKittiStateDim, "KittiStats: states must be (..., 5), got ",
            state.sizes());
  DND_CHECK(state_mean.size() == 5 && state_std.size() == 5, "KittiStats: state statistics are not set");
  return state * as_tensor(state_std, state) + as_tensor(state_mean, state);
}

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
  DND_CHECK(is_two_digits(id), "write_kitti_sequence: sequence id must be two digits, got '", id, "'");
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
