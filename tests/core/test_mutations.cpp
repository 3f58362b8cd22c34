// Seeded byte-level mutations of valid input files: every mutant must load, or fail with a project error
// (dnd::Error) that names the file. A crash, a hang, a foreign exception or a non-finite value returned
// without an error fails the test.
#include "tests/test_support.h"

#include <torch/torch.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>

#include "datasets/disk_dataset.h"
#include "datasets/disk_generator.h"
#include "datasets/kitti_dataset.h"
#include "models/diffusion_update.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"

namespace {

namespace fs = std::filesystem;

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void write_file(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

// One to three edits: a byte replaced by any byte or by a character that matters to the format, a byte
// deleted, a character inserted, a short span duplicated, or the file cut short.
std::string mutate(const std::string& original, std::mt19937_64& rng) {
  static const std::string specials = "0123456789.-+eE,:; \t\n[]{}#\"'!&*?|>%@`~\\x";
  std::string s = original;
  const int edits = 1 + static_cast<int>(rng() % 3);
  for (int e = 0; e < edits && !s.empty(); ++e) {
    const size_t at = rng() % s.size();
    switch (rng() % 6) {
      case 0: s[at] = static_cast<char>(rng() % 256); break;
      case 1: s[at] = specials[rng() % specials.size()]; break;
      case 2: s.erase(at, 1); break;
      case 3: s.insert(at, 1, specials[rng() % specials.size()]); break;
      case 4: s.insert(at, s.substr(at, 1 + rng() % 8)); break;
      default: s.resize(at); break;
    }
  }
  return s;
}

// Runs `load` on `count` mutants of `original` written to `path`; counts those that loaded.
template <class Load>
int64_t run_mutants(const std::string& original, const std::string& path, int64_t count, uint64_t seed,
                    Load load) {
  std::mt19937_64 rng(seed);
  const std::string name = fs::path(path).filename().string();
  int64_t loaded = 0;
  for (int64_t i = 0; i < count; ++i) {
    const std::string mutant = mutate(original, rng);
    write_file(path, mutant);
    try {
      load();
      ++loaded;
    } catch (const dnd::Error& error) {
      const std::string message = error.what();
      if (message.find(name) == std::string::npos) {
        FAIL_CHECK("mutant " << i << " of " << name << ": the error does not name the file: " << message);
      }
    }
  }
  return loaded;
}

bool finite(const torch::Tensor& t) { return torch::isfinite(t).all().item<bool>(); }

}  // namespace

TEST_CASE("mutations: configs, labels.csv, pose files and checkpoints load or fail naming the file",
          "[mutations][robustness]") {
  dnd::testing::ScratchDir dir("mutations");

  SECTION("2000 mutants of a resolved config") {
    const auto config = dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"));
    const std::string original = dnd::to_yaml(config, true);
    const std::string path = dir.file("mutant.yaml");
    const int64_t loaded = run_mutants(original, path, 2000, 11, [&] {
      const auto c = dnd::load_config(path);
      CHECK(std::isfinite(c.optim.lr));
      CHECK(std::isfinite(c.disk.generator.process_noise));
    });
    CHECK(loaded > 0);      // e.g. a changed comment or a changed but valid value
    CHECK(loaded < 2000);   // most edits break something
  }

  SECTION("1500 mutants of a disk sequence's labels.csv") {
    auto g = dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml")).disk.generator;
    dnd::datasets::generate_disk_split(g, 3, dir.file("disks"), "train", 1, 1, true);
    const dnd::datasets::DiskSequenceReader reader(dir.file("disks"), "train");
    const std::string path = dir.file("disks/train/seq_00000/labels.csv");
    const std::string original = read_file(path);
    const int64_t loaded = run_mutants(original, path, 1500, 12, [&] {
      const auto t = reader.load(0);
      CHECK(finite(t.position));
      CHECK(finite(t.velocity));
    });
    CHECK(loaded < 1500);
  }

  SECTION("1500 mutants of a KITTI pose file") {
    const int64_t n = 6;
    const auto images = torch::randint(0, 255, {n, 3, 8, 16}, torch::kUInt8);
    auto poses = torch::zeros({n, 12}, torch::kFloat64);
    for (int64_t i = 0; i < n; ++i) {  // identity rotation, 1 m per frame forward (t_z)
      poses[i][0] = 1;
      poses[i][5] = 1;
      poses[i][10] = 1;
      poses[i][11] = static_cast<double>(i);
    }
    dnd::datasets::write_kitti_sequence(dir.file("kitti"), "00", images, images, poses,
                                        torch::arange(n, torch::kFloat64) * 0.1);
    dnd::KittiDataConfig config;
    config.dir = dir.file("kitti");
    config.image_height = 8;
    config.image_width = 16;
    const std::string path = dir.file("kitti/poses/00.txt");
    const std::string original = read_file(path);
    const int64_t loaded = run_mutants(original, path, 1500, 13, [&] {
      const auto trajectories = dnd::datasets::KittiReader(config).load_all({"00"});
      for (const auto& t : trajectories) CHECK(finite(t.state));
    });
    CHECK(loaded < 1500);
  }

  SECTION("1000 mutants of a checkpoint") {
    const auto config = dnd::parse_config("{}", "test",
                                          {"model.unet.down_dims=[8,16]", "model.unet.step_embed_dim=8",
                                           "model.unet.global_cond_dim=3", "model.unet.n_groups=4"});
    dnd::models::DiffusionUpdate update(config.model.unet, config.diffusion);
    dnd::Checkpoint c;
    c.config_yaml = dnd::to_yaml(config);
    c.step = 7;
    c.model = dnd::state_dict(*update);
    c.ema = c.model;
    const std::string path = dir.file("mutant.pt");
    dnd::save_checkpoint(c, path);
    const std::string original = read_file(path);
    const int64_t loaded = run_mutants(original, path, 1000, 14, [&] {
      const auto loaded_checkpoint = dnd::load_checkpoint(path);
      CHECK(loaded_checkpoint.step == 7);  // only an edit of the checksum comment's tag can leave it readable
      for (const auto& [name, tensor] : loaded_checkpoint.model) CHECK(finite(tensor));
    });
    CHECK(loaded < 50);
  }
}
