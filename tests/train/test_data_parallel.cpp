// Data-parallel training (src/core/distributed.h, train/trainer.h) through the `dnd` executable beside the
// test binary: ranks over Gloo on the loopback against one process, a killed rank, a resumed group.
#include "tests/test_support.h"

#include <signal.h>
#include <sys/wait.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "src/core/checkpoint.h"
#include "src/core/distributed.h"
#include "src/core/processes.h"

namespace {

namespace fs = std::filesystem;

std::string dnd_executable() {
  return (fs::path(dnd::this_executable()).parent_path() / "dnd").string();
}

// `dnd train` of the toy config (10 steps unless `extra`, overrides or flags, says otherwise), as one process
// or
// `--nproc ranks`.
bool train_toy(const std::string& run_dir, int64_t batch, int64_t ranks,
               const std::vector<std::string>& extra = {}) {
  std::vector<std::string> args = {dnd_executable(),
                                   "train",
                                   std::string(DND_SOURCE_DIR) + "/configs/toy/default.yaml",
                                   "train.steps=10",
                                   "train.log_every=1",
                                   "train.checkpoint_every=100",
                                   "train.batch_size=" + std::to_string(batch),
                                   "train.run_dir=" + run_dir,
                                   "--quiet",
                                   "--threads",
                                   "1",
                                   "--nproc",
                                   std::to_string(ranks)};
  args.insert(args.end(), extra.begin(), extra.end());
  return dnd::run_processes({{args, run_dir + ".log"}}, 1).front();
}

std::string read_file(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

int64_t count_lines(const std::string& path) {
  const auto text = read_file(path);
  return std::count(text.begin(), text.end(), '\n');
}

// The largest ||a - b|| / ||a|| (Frobenius norms) over the tensors of two state dicts with the same names.
// Per element the first AdamW steps, g / (|g| + eps), turn the float-rounding differences of a gradient near
// zero into differences of up to 1e-5 of the tensor's largest weight; over a tensor they stay near 1e-7.
double max_relative_difference(const dnd::TensorMap& a, const dnd::TensorMap& b) {
  REQUIRE(a.size() == b.size());
  double worst = 0;
  for (const auto& [name, tensor] : a) {
    const auto it = b.find(name);
    REQUIRE(it != b.end());
    const double norm = tensor.to(torch::kFloat64).norm().item<double>();
    const double difference =
        (tensor.to(torch::kFloat64) - it->second.to(torch::kFloat64)).norm().item<double>();
    worst = std::max(worst, norm > 0 ? difference / norm : difference);
  }
  return worst;
}

}  // namespace

TEST_CASE(
    "data-parallel training: 2 ranks equal one process of twice the batch, a killed rank ends the other, a "
    "resumed group continues",
    "[distributed]") {
  if (!dnd::data_parallel_available() || !fs::exists(dnd_executable())) {
    std::cout
        << "[dnd-skipped] no c10d Gloo in this build (libgloo-dev) or no dnd executable beside the tests"
        << std::endl;
    return;
  }
  dnd::testing::ScratchDir dir("data_parallel");

  SECTION("2 ranks of batch 16 against 1 process of batch 32: the weights after 5 steps agree to 1e-5") {
    REQUIRE(train_toy(dir.file("one"), 32, 1, {"train.steps=5"}));
    REQUIRE(train_toy(dir.file("two"), 16, 2, {"train.steps=5"}));
    const auto one = dnd::load_checkpoint(dir.file("one") + "/checkpoints/latest.pt");
    const auto two = dnd::load_checkpoint(dir.file("two") + "/checkpoints/latest.pt");
    CHECK(two.step == 5);
    const double weights = max_relative_difference(one.model, two.model);
    const double ema = max_relative_difference(one.ema, two.ema);
    INFO("weights " << weights << ", EMA " << ema);
    CHECK(weights < 1e-5);
    CHECK(ema < 1e-5);
    // The second rank's half of the batch counts: one process of batch 16 alone ends elsewhere.
    REQUIRE(train_toy(dir.file("half"), 16, 1, {"train.steps=5"}));
    CHECK(max_relative_difference(dnd::load_checkpoint(dir.file("half") + "/checkpoints/latest.pt").model,
                                  two.model) > 1e-3);
    // Rank 0 alone writes the run folder: one metrics row per step, samples/s counting both ranks.
    CHECK(count_lines(dir.file("two") + "/metrics.csv") == 6);  // header + 5 rows
  }

  SECTION(
      "KITTI (smoke set, the sensor's stage, no dropout): 2 ranks of batch 4 against 1 process of batch 8") {
    // Dropout masks come from LibTorch's global generator, seeded per rank (as in PyTorch's DDP): without
    // dropout every draw is the global batch's. The smoke set's diffusion stages are no test of this: their
    // U-Net normalises groups of 4 values, and one process alone, at 1 and at 2 threads, ends 4 steps apart
    // by gradient norms of 790 and 123.
    const std::string config = std::string(DND_SOURCE_DIR) + "/configs/kitti/smoke.yaml";
    const std::string data = "kitti.data.dir=" + dir.file("kitti_data");
    REQUIRE(dnd::run_processes(
                {{{dnd_executable(), "generate-kitti", config, data}, dir.file("generate.log")}}, 1)
                .front());
    auto train = [&](const std::string& run, int64_t batch, int64_t ranks) {
      const bool ok =
          dnd::run_processes(
              {{{dnd_executable(), "train", config, data, "train.run_dir=" + dir.file(run),
                 "train.batch_size=" + std::to_string(batch), "train.stage=0", "train.steps=5",
                 "model.kitti_cnn.dropout=0", "--quiet", "--threads", "1", "--nproc", std::to_string(ranks)},
                dir.file(run + ".log")}},
              1)
              .front();
      if (!ok) std::cout << read_file(dir.file(run + ".log")) << std::endl;  // the rank's error
      return ok;
    };
    REQUIRE(train("kitti_one", 8, 1));
    REQUIRE(train("kitti_two", 4, 2));
    const double weights =
        max_relative_difference(dnd::load_checkpoint(dir.file("kitti_one") + "/checkpoints/latest.pt").model,
                                dnd::load_checkpoint(dir.file("kitti_two") + "/checkpoints/latest.pt").model);
    INFO("weights " << weights);
    CHECK(weights < 1e-5);
  }

  SECTION("a resumed 2-rank run continues bit for bit") {
    REQUIRE(train_toy(dir.file("straight"), 16, 2));
    REQUIRE(train_toy(dir.file("resumed"), 16, 2, {"--stop-after", "4"}));
    CHECK(dnd::load_checkpoint(dir.file("resumed") + "/checkpoints/latest.pt").step == 4);
    REQUIRE(train_toy(dir.file("resumed"), 16, 2));
    const auto a = dnd::load_checkpoint(dir.file("straight") + "/checkpoints/latest.pt");
    const auto b = dnd::load_checkpoint(dir.file("resumed") + "/checkpoints/latest.pt");
    CHECK(b.step == 10);
    CHECK(max_relative_difference(a.model, b.model) == 0.0);
    CHECK(max_relative_difference(a.ema, b.ema) == 0.0);
    for (const auto& [name, tensor] : a.optimizer) {
      INFO(name);
      CHECK(tensor.equal(b.optimizer.at(name)));
    }
  }

  SECTION("a killed rank ends the other with an error naming its rank, within 60 s") {
    const std::string port = std::to_string(dnd::free_local_port());
    dnd::ProcessPool pool;
    std::vector<pid_t> pids;
    for (int rank = 0; rank < 2; ++rank) {
      dnd::ProcessJob job;
      job.args = {dnd_executable(),
                  "train",
                  std::string(DND_SOURCE_DIR) + "/configs/toy/default.yaml",
                  "train.steps=1000000",
                  "train.log_every=1",
                  "train.run_dir=" + dir.file("killed"),
                  "--quiet",
                  "--threads",
                  "1"};
      job.log = dir.file("rank" + std::to_string(rank) + ".log");
      job.environment = {{"RANK", std::to_string(rank)},
                         {"WORLD_SIZE", "2"},
                         {"MASTER_ADDR", "127.0.0.1"},
                         {"MASTER_PORT", port}};
      pids.push_back(pool.start(job, rank));
    }
    // Both ranks are training once rank 0 has logged a few steps.
    bool training = false;
    for (int i = 0; i < 600 && !training; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      training = count_lines(dir.file("killed") + "/metrics.csv") > 3;
    }
    REQUIRE(training);
    ::kill(pids[1], SIGKILL);
    const auto killed_at = std::chrono::steady_clock::now();
    auto first = pool.wait_one();
    auto second = pool.wait_one();
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - killed_at).count();
    CHECK_FALSE(first.ok);
    CHECK_FALSE(second.ok);
    CHECK(seconds < 60);
    CHECK_THAT(read_file(dir.file("rank0.log")), Catch::Contains("data-parallel training, rank 0 of 2"));
  }
}
