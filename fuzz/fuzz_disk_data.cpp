// The disk dataset's readers: a manifest.yaml (input bytes starting with 'M') or a labels.csv (any other
// first byte; the rest of the input is the file) in a small generated split, read as training reads them.
#include <cstddef>
#include <cstdint>

#include "datasets/disk_dataset.h"
#include "datasets/disk_generator.h"
#include "fuzz/fuzz_support.h"
#include "src/core/config.h"

namespace {
std::string root;
dnd::DiskGeneratorConfig generator;
}

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  at::set_num_threads(1);
  root = dnd::fuzz::scratch_dir("disk_data");
  generator = dnd::parse_config("{}", "fuzz", {"task=disk"}).disk.generator;
  generator.frames = 6;
  generator.image_size = 16;
  generator.distractors = 2;
  generator.radius_min = 2;
  generator.radius_max = 3;
  generator.position_margin = 3;
  generator.occlusion_pixels = 2;
  dnd::datasets::generate_disk_split(generator, 1, root, "train", 2, 1, true);
  dnd::fuzz::offer_seed(root + "/train/manifest.yaml", "manifest", "M");
  dnd::fuzz::offer_seed(root + "/train/seq_00000/labels.csv", "labels", "L");
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const bool manifest = data[0] == 'M';
  static const std::string manifest_path = root + "/train/manifest.yaml", labels_path = root + "/train/seq_00000/labels.csv";
  static const std::string manifest_text = dnd::fuzz::read_file(manifest_path), labels_text = dnd::fuzz::read_file(labels_path);
  dnd::fuzz::write_file(manifest ? manifest_path : labels_path, data + 1, size - 1);
  dnd::fuzz::guarded([&] {
    dnd::datasets::DiskSequenceReader reader(root, "train");
    reader.check_generated_by(generator);
    if (reader.size() > 0) reader.load(0);
  });
  const std::string& original = manifest ? manifest_text : labels_text;
  dnd::fuzz::write_file(manifest ? manifest_path : labels_path, original.data(), original.size());
  return 0;
}
