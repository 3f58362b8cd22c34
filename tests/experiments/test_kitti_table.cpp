#include "tests/test_support.h"

#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <vector>

#include "datasets/kitti_generator.h"
#include "experiments/kitti_table.h"
#include "experiments/table_runs.h"

TEST_CASE("dnd table for KITTI: every row of the smoke preset trains, evaluates on test and val, and resumes",
          "[table][kitti]") {
  namespace fs = std::filesystem;
  dnd::testing::ScratchDir dir("kitti_table");
  auto preset = dnd::experiments::load_table_preset(dnd::testing::source_path("configs/kitti/table_smoke.yaml"));
  REQUIRE(preset.task == dnd::Task::kKitti);
  CHECK(preset.folds == std::vector<int64_t>{0, 1});
  preset.folds = {0};
  // One seed and no grids here (the protocol of grids and seeds is tested on the disk table,
  // tests/experiments/test_table_protocol.cpp): one run folder per run and fold.
  CHECK(preset.seeds == std::vector<int64_t>{0, 1});
  preset.seeds.clear();
  preset.grid_points = 0;
  for (auto& run : preset.runs) run.grid.clear();
  preset.run_dir = dir.file("out");
  preset.overrides.push_back("kitti.data.dir=" + dir.file("data"));
  const auto data = dnd::load_config(preset.data_config, {"kitti.data.dir=" + dir.file("data")});
  dnd::datasets::generate_kitti(data.kitti.generator, data.seed, data.kitti.data.dir, 1, true);

  dnd::experiments::TableOptions options;
  options.quiet = true;
  const auto rows = dnd::experiments::run_kitti_table(preset, options);
  REQUIRE(rows.size() == preset.rows.size() + 1);  // and dead reckoning
  CHECK(rows.back().name.find("Dead reckoning") != std::string::npos);
  for (const auto& r : rows) {
    INFO(r.name);
    REQUIRE(r.m_per_m.size() == 1);
    REQUIRE(r.val_m_per_m.size() == 1);
    CHECK(std::isfinite(r.mean_m_per_m));
    CHECK(std::isfinite(r.mean_deg_per_m));
    CHECK(std::isfinite(r.val_mean_m_per_m));
    CHECK(r.mean_m_per_m == r.m_per_m[0]);
    CHECK(r.se_m_per_m == 0.0);  // one fold
    CHECK((r.kind == "smoother") == (r.name.rfind("E2E", 0) == 0));
    if (&r != &rows.back()) {
      CHECK(r.parameters > 0);
      CHECK(r.steps_per_second > 0);
      CHECK(r.train_seconds > 0);
    }
  }
  // The test sequence of fold 0 is 00 and its validation sequence 02: different windows, different scores.
  CHECK(rows.back().m_per_m[0] != rows.back().val_m_per_m[0]);
  for (const auto* file : {"table.md", "table.json", "table.csv", "table_bars.png"}) {
    INFO(file);
    CHECK(fs::exists(fs::path(preset.run_dir) / file));
  }
  std::ifstream json_file(fs::path(preset.run_dir) / "table.json");
  const auto json = nlohmann::json::parse(json_file);
  CHECK(json["rows"].size() == rows.size());
  CHECK(json["rows"][0]["per_fold"]["m_per_m"].size() == 1);
  CHECK(fs::exists(fs::path(preset.run_dir) / "runs" / "dekf" / "fold_0" / "checkpoints" / "latest.pt"));
  CHECK(fs::exists(fs::path(preset.run_dir) / "rows" / "dekf" / "fold_0" / "test" / "result.json"));

  // A second call trains nothing and reproduces every number.
  const auto stamp = fs::last_write_time(fs::path(preset.run_dir) / "runs" / "dekf" / "fold_0" / "train_seconds.txt");
  const auto again = dnd::experiments::run_kitti_table(preset, options);
  CHECK(fs::last_write_time(fs::path(preset.run_dir) / "runs" / "dekf" / "fold_0" / "train_seconds.txt") == stamp);
  for (size_t i = 0; i < rows.size(); ++i) {
    INFO(rows[i].name);
    CHECK(again[i].mean_m_per_m == Approx(rows[i].mean_m_per_m).epsilon(1e-9));
  }

  // Every row's evaluation is recorded per fold: without the checkpoints (the table continued elsewhere
  // from its progress files) nothing trains and every number is the same to the last bit.
  for (const auto& file : dnd::experiments::table_progress_files(preset)) CHECK(fs::path(file).extension() != ".pt");
  std::vector<fs::path> checkpoints;
  for (const auto& entry : fs::recursive_directory_iterator(fs::path(preset.run_dir) / "runs")) {
    if (entry.path().filename() == "checkpoints") checkpoints.push_back(entry.path());
  }
  REQUIRE_FALSE(checkpoints.empty());
  for (const auto& folder : checkpoints) fs::remove_all(folder);
  CHECK(dnd::experiments::needed_table_jobs(preset, preset.rows, preset.folds).empty());
  const auto resumed = dnd::experiments::run_kitti_table(preset, options);
  for (size_t i = 0; i < rows.size(); ++i) {
    INFO(rows[i].name);
    CHECK(resumed[i].m_per_m == rows[i].m_per_m);
    CHECK(resumed[i].val_deg_per_m == rows[i].val_deg_per_m);
    CHECK(resumed[i].belief.nll_sum == rows[i].belief.nll_sum);
    CHECK(resumed[i].parameters == rows[i].parameters);
    CHECK(resumed[i].steps_per_second == rows[i].steps_per_second);
    CHECK(resumed[i].kind == rows[i].kind);
  }
  CHECK_FALSE(fs::exists(fs::path(preset.run_dir) / "runs" / "dekf" / "fold_0" / "checkpoints"));
}
