// The KITTI readers: a poses file (input bytes starting with 'P') or a frame cache file (any other first
// byte; the rest of the input is the file) of a small sequence in the raw layout, read as training reads them.
#include <torch/torch.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>

#include "datasets/kitti_dataset.h"
#include "fuzz/fuzz_support.h"
#include "src/core/config.h"

namespace {
dnd::KittiDataConfig data;
std::string poses_path, cache_path;
std::string poses_text, cache_bytes;

void read_sequence() {
  const dnd::datasets::KittiReader reader(data);
  for (const auto& id : reader.sequences()) reader.load(id, 2, false);
}
}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  at::set_num_threads(1);
  const std::string root = dnd::fuzz::scratch_dir("kitti_data");
  const int64_t frames = 5, height = 6, width = 12;
  auto images = torch::randint(0, 256, {frames, 3, height, width}, torch::kInt64).to(torch::kUInt8);
  auto poses = torch::zeros({frames, 12}, torch::kFloat64);
  for (int64_t i = 0; i < frames; ++i) {  // straight ahead at 1 m per frame
    poses[i][0] = poses[i][5] = poses[i][10] = 1.0;
    poses[i][11] = static_cast<double>(i);
  }
  dnd::datasets::write_kitti_sequence(root, "00", images, images, poses, torch::arange(frames, torch::kFloat64) * 0.1);
  data.dir = root;
  data.image_height = height;
  data.image_width = width;
  data.cache_dir = root + "/cache";
  read_sequence();  // writes the cache
  poses_path = root + "/poses/00.txt";
  for (const auto& entry : std::filesystem::directory_iterator(data.cache_dir))
    if (entry.path().filename().string().find("image_2") != std::string::npos) cache_path = entry.path().string();
  if (cache_path.empty()) dnd::fuzz::finding("the KITTI reader wrote no cache file");
  poses_text = dnd::fuzz::read_file(poses_path);
  cache_bytes = dnd::fuzz::read_file(cache_path);
  dnd::fuzz::offer_seed(poses_path, "poses", "P");
  dnd::fuzz::offer_seed(cache_path, "cache", "C");
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* input, size_t size) {
  if (size == 0) return 0;
  const bool poses = input[0] == 'P';
  const std::string& path = poses ? poses_path : cache_path;
  dnd::fuzz::write_file(path, input + 1, size - 1);
  dnd::fuzz::guarded(read_sequence);
  const std::string& original = poses ? poses_text : cache_bytes;
  dnd::fuzz::write_file(path, original.data(), original.size());
  return 0;
}
