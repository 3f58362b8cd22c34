#include "tests/test_support.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>
#include <string>
#include <vector>

#include "datasets/disk_generator.h"
#include "datasets/kitti_dataset.h"
#include "eval/belief_scores.h"
#include "experiments/disk_table.h"
#include "experiments/table_checks.h"
#include "experiments/table_runs.h"
#include "experiments/table_statistics.h"
#include "src/core/checkpoint.h"
#include "train/trainer.h"

namespace ex = dnd::experiments;
namespace fs = std::filesystem;

TEST_CASE("table statistics and belief scores against hand computations", "[table][statistics]") {
  SECTION("paired difference over seeds and units") {
    // d = a - b = [[-1, 0, -2], [-2, -1, -3]]: seed means -1, -2 (seed SE 0.5); unit means -1.5, -0.5, -2.5
    // (sample std 1, unit SE 1/sqrt(3)); SE = sqrt(0.25 + 1/3).
    const ex::SeedScores b{{2, 2, 5}, {3, 4, 6}};
    const ex::SeedScores a{{1, 2, 3}, {1, 3, 3}};
    const auto d = ex::paired_difference(a, b);
    CHECK(d.mean == Approx(-1.5));
    CHECK(d.seed_se == Approx(0.5));
    CHECK(d.unit_se == Approx(1 / std::sqrt(3.0)));
    CHECK(d.se == Approx(std::sqrt(0.25 + 1.0 / 3)));
    CHECK(d.seeds == 2);
    CHECK(d.units == 3);
    // 1.5 < 2 SE = 1.528: "a < b" does not hold, "a <= b" does; "b <= a" does not (b is worse by 1.5 < 2 SE: it
    // holds too), and a difference of 2 with no noise holds.
    CHECK_FALSE(ex::claim_holds(d, true));
    CHECK(ex::claim_holds(d, false));
    CHECK(ex::claim_holds(ex::paired_difference({{0, 0}}, {{2, 2}}), true));
    CHECK_FALSE(ex::claim_holds(ex::paired_difference({{3, 3}}, {{1, 1}}), false));
    // One seed: no seed SE; the unit SE alone.
    const auto one = ex::summarize_seeds({{1, 2, 3, 4}});
    CHECK(one.seed_se == 0);
    CHECK(one.unit_se == Approx(std::sqrt(5.0 / 3 / 4)));
    CHECK_THROWS_WITH(ex::paired_difference({{1, 2}}, {{1, 2, 3}}), Catch::Contains("units"));
    CHECK_THROWS_WITH(ex::summarize_seeds({{1, 2}, {1}}), Catch::Contains("same units"));
  }

  SECTION("a 2-D Gaussian belief: NLL and coverage") {
    // Mean 0, P = diag(4, 1). Truth (2, 1): d^2 = 2, NLL = 1 + log(2 pi) + log(4)/2, outside 1 sigma, inside
    // 2 sigma and inside the regions of p >= 0.7 (-2 log(0.3) = 2.41 >= 2 > -2 log(0.4) = 1.83). Truth (0.5, 0.5):
    // d^2 = 0.3125, inside 1 sigma and the regions of p >= 0.2 (-2 log(0.8) = 0.446).
    dnd::eval::BeliefScores s;
    const auto means = torch::zeros({2, 2}, torch::kFloat64);
    const auto cov = torch::diag(torch::tensor({4.0, 1.0}, torch::kFloat64)).expand({2, 2, 2});
    const auto truth = torch::tensor({2.0, 1.0, 0.5, 0.5}, torch::kFloat64).view({2, 2});
    dnd::eval::score_gaussian_beliefs(means, cov, truth, s, 0.0);
    REQUIRE(s.steps == 2);
    const double nll0 = 1 + std::log(2 * M_PI) + 0.5 * std::log(4.0);
    const double nll1 = 0.15625 + std::log(2 * M_PI) + 0.5 * std::log(4.0);
    CHECK(s.nll() == Approx((nll0 + nll1) / 2));
    CHECK(s.coverage_1sigma() == Approx(0.5));
    CHECK(s.coverage_2sigma() == Approx(1.0));
    const std::vector<double> expected{0, 0.5, 0.5, 0.5, 0.5, 0.5, 1, 1, 1};  // p = 0.1 .. 0.9
    for (size_t l = 0; l < expected.size(); ++l) CHECK(s.coverage(l) == Approx(expected[l]));
  }

  SECTION("particles: their sample Gaussian") {
    const auto particles = torch::tensor({0.0, 0.0, 2.0, 0.0, 0.0, 2.0, 2.0, 2.0}).view({1, 4, 2});
    const auto [mean, cov] = dnd::eval::particle_gaussian(particles);
    CHECK(dnd::testing::max_abs_diff(mean, torch::tensor({{1.0, 1.0}}, torch::kFloat64)) < 1e-12);
    // Deviations +-1 in each coordinate, uncorrelated: the sample variance 4 / 3.
    CHECK(dnd::testing::max_abs_diff(cov, torch::diag(torch::tensor({4.0 / 3, 4.0 / 3}, torch::kFloat64)).unsqueeze(0)) <
          1e-12);
    // Weighted: all weight on the first two particles -> mean (1, 0), variance 1 in x and 0 in y.
    const auto log_w = torch::tensor({std::log(0.5), std::log(0.5), -1e9, -1e9}).view({1, 4});
    const auto [wm, wc] = dnd::eval::particle_gaussian(particles, log_w);
    CHECK(dnd::testing::max_abs_diff(wm, torch::tensor({{1.0, 0.0}}, torch::kFloat64)) < 1e-6);
    CHECK(dnd::testing::max_abs_diff(wc, torch::diag(torch::tensor({1.0, 0.0}, torch::kFloat64)).unsqueeze(0)) < 1e-6);
  }

  SECTION("the sanity flag: a learned row worse than the sensor alone on val") {
    std::vector<ex::DiskTableRow> rows(4);
    rows[0].name = "Sensor alone";
    rows[0].filter = "sensor";
    rows[0].kind = "reference";
    rows[0].val_rmse = 2.0;
    rows[0].parameters = 10;
    rows[1].name = "LSTM";
    rows[1].val_rmse = 2.5;
    rows[1].parameters = 10;
    rows[2].name = "DnD";
    rows[2].val_rmse = 1.5;
    rows[2].parameters = 10;
    rows[3].name = "Process model";
    rows[3].kind = "reference";
    rows[3].val_rmse = 9.0;
    ex::flag_rows_worse_than_sensor(rows, [](const ex::DiskTableRow& r) { return r.val_rmse; }, "px");
    CHECK(rows[0].warning.empty());
    CHECK_THAT(rows[1].warning, Catch::Contains("val 2.5 px is worse than Sensor alone's 2 px"));
    CHECK(rows[2].warning.empty());
    CHECK(rows[3].warning.empty());  // no learned filter

    // The grid section's final score of a run comes from its row without `set:`, its own filter before the
    // sensor alone's.
    ex::TablePreset preset;
    preset.rows = {{"Sensor alone", "vint", "", "", "sensor", {}},
                   {"VinT", "vint", "", "", "", {}},
                   {"DnD with gt", "dnd", "", "", "", {"disk.eval_prior_from_truth=true"}},
                   {"Only sensor", "pkf", "", "", "sensor", {}}};
    std::vector<ex::DiskTableRow> scored(4);
    for (size_t i = 0; i < scored.size(); ++i) {
      scored[i].name = preset.rows[i].name;
      scored[i].val_rmse = 1.0 + static_cast<double>(i);
    }
    const auto finals =
        ex::final_val_scores(preset, scored, [](const ex::DiskTableRow& r) { return std::vector<double>{r.val_rmse}; });
    CHECK(finals.size() == 2);
    CHECK(finals.at("vint") == std::vector<double>{2.0});
    CHECK(finals.at("pkf") == std::vector<double>{4.0});
    CHECK(finals.count("dnd") == 0);
  }

  SECTION("nested KITTI validation: no fold validates on its own test sequence") {
    for (const std::string scheme : {"kitti10", "kitti11"}) {
      for (int64_t k = 0; k < dnd::datasets::kitti_fold_count(scheme); ++k) {
        const auto f = dnd::datasets::kitti_fold(scheme, k, 1);
        INFO(scheme << " fold " << k);
        REQUIRE(f.val.size() == 1);
        CHECK(f.val.front() != f.test);
        CHECK(std::find(f.train.begin(), f.train.end(), f.test) == f.train.end());
        CHECK(std::find(f.train.begin(), f.train.end(), f.val.front()) == f.train.end());
      }
    }
  }
}

TEST_CASE("dnd table --rows: a comma-separated list of row names that may hold commas", "[table]") {
  const auto preset = ex::load_table_preset(dnd::testing::source_path("configs/kitti/table_smoke.yaml"));
  CHECK(ex::split_row_names(preset, "") == std::vector<std::string>{});
  CHECK(ex::split_row_names(preset, "E2E Loss, Vel,dEKF,E2E Loss, Pos") ==
        std::vector<std::string>{"E2E Loss, Vel", "dEKF", "E2E Loss, Pos"});
  CHECK(ex::split_row_names(preset, "Sensor alone,,DnD (3L)") == std::vector<std::string>{"Sensor alone", "DnD (3L)"});
  CHECK_THROWS_WITH(ex::split_row_names(preset, "dEKF,E2E Loss"),
                    Catch::Contains("no row named 'E2E Loss'") && Catch::Contains("'E2E Loss, Vel'"));
  CHECK_THROWS_WITH(ex::split_row_names(preset, "dEK"), Catch::Contains("table_smoke.yaml: --rows"));
}

TEST_CASE("table presets: a fold listed twice and two rows sharing a folder are refused", "[table]") {
  dnd::testing::ScratchDir dir("table_refusals");
  std::ifstream in(dnd::testing::source_path("configs/kitti/table_smoke.yaml"));
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string smoke = dnd::testing::source_path("configs/kitti/smoke.yaml");
  for (size_t at = 0; (at = text.find(" smoke.yaml", at)) != std::string::npos; at += smoke.size() + 1)
    text.replace(at, 11, " " + smoke);
  const auto load_with = [&](const std::string& from, const std::string& to) {
    auto t = text;
    const size_t at = t.find(from);
    REQUIRE(at != std::string::npos);
    t.replace(at, from.size(), to);
    std::ofstream(dir.file("table.yaml")) << t;
    return ex::load_table_preset(dir.file("table.yaml"));
  };
  CHECK_NOTHROW(load_with("folds: [0, 1]", "folds: [0, 1]"));
  CHECK_THROWS_WITH(load_with("folds: [0, 1]", "folds: [1, 1]"), Catch::Contains("table.folds lists 1 twice"));
  // The strict reader: a key twice in one map is refused, not read as its first value.
  CHECK_THROWS_WITH(load_with("folds: [0, 1]", "folds: [0, 1], folds: [0]"),
                    Catch::Contains("table.yaml") && Catch::Contains("appears twice"));
  // A run's own grid_fraction: in (0, 1], and the table's where it has none.
  const auto own = load_with("train.stage=3], grid: *lr}", "train.stage=3], grid: *lr, grid_fraction: 1}");
  CHECK(own.run_grid_fraction("dekf") == 1);
  CHECK(own.run_grid_fraction("sensor") == own.grid_fraction);
  CHECK_THROWS_WITH(load_with("train.stage=3], grid: *lr}", "train.stage=3], grid: *lr, grid_fraction: 1.5}"),
                    Catch::Contains("runs.dekf.grid_fraction must be in (0, 1]"));
  // "dEKF" and "dekf" have one slug, so one folder.
  CHECK_THROWS_WITH(load_with("{name: dUKF, run: dukf", "{name: dekf, run: dukf"),
                    Catch::Contains("row 'dEKF'") && Catch::Contains("rows/dekf") && Catch::Contains("row 'dekf''s"));
}

TEST_CASE("table presets: extends takes the parent's protocol, renaming its run configs", "[table]") {
  const auto clean = ex::load_table_preset(dnd::testing::source_path("configs/kitti/table_cpu.yaml"));
  const auto hard = ex::load_table_preset(dnd::testing::source_path("configs/kitti/table_hard_cpu.yaml"));
  CHECK(hard.name == "KITTI table (hard synthetic set)");
  CHECK(hard.run_dir == "runs/kitti-hard-table");
  CHECK(std::filesystem::path(hard.data_config).filename() == "hard_cpu.yaml");
  CHECK(hard.seeds == clean.seeds);
  CHECK(hard.grid_points == clean.grid_points);
  CHECK(hard.grid_fraction == clean.grid_fraction);
  CHECK(hard.overrides == clean.overrides);
  CHECK(hard.folds == clean.folds);
  REQUIRE(hard.runs.size() == clean.runs.size());
  for (size_t i = 0; i < clean.runs.size(); ++i) {
    const auto &c = clean.runs[i], &h = hard.runs[i];
    INFO("run " << c.name);
    CHECK(h.name == c.name);
    CHECK(h.after == c.after);
    CHECK(h.overrides == c.overrides);
    CHECK(h.grid == c.grid);
    const auto file = std::filesystem::path(c.config_path).filename().string();
    CHECK(std::filesystem::path(h.config_path).filename().string() == "hard_" + file);
  }
  REQUIRE(hard.rows.size() == clean.rows.size());
  for (size_t i = 0; i < clean.rows.size(); ++i) CHECK(hard.rows[i].name == clean.rows[i].name);
  REQUIRE(hard.claims.size() == clean.claims.size());
  for (size_t i = 0; i < clean.claims.size(); ++i) CHECK(hard.claims[i].text() == clean.claims[i].text());

  // Refusals: a rename no parent run uses, a cycle, a parent in another folder, configs without extends.
  dnd::testing::ScratchDir dir("table_extends");
  const auto kitti = std::filesystem::path(dnd::testing::source_path("configs/kitti"));
  std::ofstream(dir.file("parent.yaml")) << "extends: child.yaml\n";
  const auto write = [&](const std::string& text) {
    std::ofstream(dir.file("child.yaml")) << text;
    return dir.file("child.yaml");
  };
  CHECK_THROWS_WITH(ex::load_table_preset(write("extends: parent.yaml\n")), Catch::Contains("extends cycle"));
  CHECK_THROWS_WITH(ex::load_table_preset(write("extends: " + (kitti / "table_cpu.yaml").string() + "\n")),
                    Catch::Contains("a table preset in the same folder"));
  CHECK_THROWS_WITH(ex::load_table_preset(write("configs: {cpu.yaml: hard_cpu.yaml}\ntable: {name: x}\n")),
                    Catch::Contains("child.yaml: 'configs:'"));
  std::ofstream(dir.file("config.yaml")) << "kitti: {method: dekf}\n";
  CHECK_THROWS_WITH(ex::load_table_preset(write("extends: config.yaml\n")), Catch::Contains("is not a table preset"));
  // A preset that only extends is a preset; a config that extends a config is not.
  CHECK(ex::is_table_preset(write("extends: config.yaml\nkitti: {method: dukf}\n")) == false);
  CHECK(ex::is_table_preset((kitti / "table_hard_cpu.yaml").string()));
  CHECK_FALSE(ex::is_table_preset((kitti / "hard_cpu.yaml").string()));
  std::filesystem::copy_file(kitti / "table_cpu.yaml", dir.file("clean.yaml"));
  CHECK(ex::is_table_preset(write("extends: clean.yaml\nconfigs: {cpu.yaml: hard_cpu.yaml}\n")));
  CHECK_THROWS_WITH(ex::load_table_preset(write("extends: clean.yaml\nconfigs: {cpu_3l.yaml: hard_cpu_2l.yaml}\n")),
                    Catch::Contains("configs renames 'cpu_3l.yaml', which no run of") && Catch::Contains("clean.yaml"));
}

namespace {

// The train, val and test splits of a disk table preset's data config.
void generate_table_data(const ex::TablePreset& preset) {
  const auto data = dnd::load_config(preset.data_config);
  for (const std::string split : {"train", "val", "test"}) {
    const auto& g = data.disk.generator;
    const int64_t n = split == "train" ? g.train_sequences : split == "val" ? g.validation_sequences : g.test_sequences;
    dnd::datasets::generate_disk_split(g, data.seed, data.disk.data.dir, split, n, 1, true);
  }
}

}  // namespace

TEST_CASE("table grids and seeds: every point trains, the lowest val score is chosen, the seeds train at it",
          "[table]") {
  dnd::testing::ScratchDir dir("table_grid");
  const auto smoke = dnd::testing::source_path("configs/disk/smoke_table.yaml");
  std::ofstream(dir.file("data.yaml")) << fmt::format("extends: {}\ndisk: {{data: {{dir: {}}}}}\n", smoke,
                                                      dir.file("data"));
  const auto write_preset = [&](const std::string& extra_run) {
    std::ofstream(dir.file("table.yaml")) << fmt::format(
        "table: {{name: grid, run_dir: {}, data: data.yaml, seeds: [0, 1], grid_points: 2, grid_fraction: 0.5}}\n"
        "runs:\n"
        "  ts1: {{config: data.yaml, set: [train.steps=8], grid: [[optim.lr=1e-3], [optim.lr=3e-4]]}}\n"
        "  ts2: {{config: data.yaml, after: ts1, set: [train.stage=2, train.steps=6],\n"
        "        grid: [[optim.lr=1e-4], [optim.lr=2e-4]]}}\n"
        "{}"
        "rows:\n"
        "  - {{name: DnD (ts2), run: ts2}}\n"
        "  - {{name: DnD (ts1), run: ts1}}\n"
        "claims:\n"
        "  - DnD (ts2) < DnD (ts1)\n"
        "  - DnD (ts2) < Process model (dead reckoning)\n",
        dir.file("out"), extra_run);
  };
  // A claim naming no row is refused, with the rows it may name.
  std::ofstream(dir.file("unknown.yaml")) << fmt::format(
      "table: {{name: grid, run_dir: {}, data: data.yaml}}\n"
      "runs:\n  ts1: {{config: data.yaml, set: [train.steps=8]}}\n"
      "rows:\n  - {{name: A, run: ts1}}\nclaims:\n  - A < Nobody\n",
      dir.file("out"));
  CHECK_THROWS_WITH(ex::load_table_preset(dir.file("unknown.yaml")),
                    Catch::Contains("names 'Nobody', which is no row") &&
                        Catch::Contains("Process model (dead reckoning), Truth where visible"));
  // The same budget for every run that trains: a run without its grid is refused when the preset is loaded.
  write_preset("  pkf: {config: data.yaml, set: [disk.method=vint]}\n");
  CHECK_THROWS_WITH(ex::load_table_preset(dir.file("table.yaml")),
                    Catch::Contains("runs.pkf.grid has 0 point(s)") && Catch::Contains("grid_points asks"));
  write_preset("");
  const auto preset = ex::load_table_preset(dir.file("table.yaml"));
  generate_table_data(preset);

  // A fake validation score: the point's learning rate, lowest for ts1's second point and ts2's first.
  std::vector<std::string> scored;
  const ex::ValScore fake = [&](const dnd::Config& config, const std::string& checkpoint, const std::string&) {
    scored.push_back(checkpoint);
    return config.train.stage == 1 ? -config.optim.lr : config.optim.lr;
  };
  // Nothing trained yet: 2 grid points and 2 seeds per run; a grid point trains half the steps (4 and 3).
  const auto before = ex::table_status(preset, preset.rows);
  CHECK_THAT(before, Catch::Contains("| ts1 | 0 / 4 | 0 / 24 | 24 steps (no finished job to time them by) |"));
  CHECK_THAT(before, Catch::Contains("| ts2 | 0 / 4 | 0 / 18 |"));
  CHECK_THAT(before, Catch::Contains("0 of 8 jobs finished, 0 of 42 steps done"));
  ex::train_table_jobs(preset, preset.rows, {-1}, {1, -1, true, fake, {}});
  const auto after = ex::table_status(preset, preset.rows);
  CHECK_THAT(after, Catch::Contains("| ts1 | 4 / 4 | 24 / 24 | nothing |"));
  CHECK_THAT(after, Catch::Contains("8 of 8 jobs finished, 42 of 42 steps done"));
  {
    // A run with no finished job is timed at the rate of a finished run of the same config and stage.
    std::ofstream(dir.file("sibling.yaml")) << fmt::format(
        "table: {{name: sibling, run_dir: {}, data: data.yaml, seeds: [0, 1], grid_points: 2, grid_fraction: 0.5}}\n"
        "runs:\n"
        "  ts1: {{config: data.yaml, set: [train.steps=8], grid: [[optim.lr=1e-3], [optim.lr=3e-4]]}}\n"
        "  ts1b: {{config: data.yaml, set: [train.steps=8, optim.weight_decay=0.02],\n"
        "         grid: [[optim.lr=1e-3], [optim.lr=3e-4]]}}\n"
        "rows:\n  - {{name: A, run: ts1}}\n  - {{name: B, run: ts1b}}\n",
        dir.file("out"));
    const auto sibling = ex::load_table_preset(dir.file("sibling.yaml"));
    const auto status = ex::table_status(sibling, sibling.rows);
    CHECK_THAT(status, Catch::Contains("| ts1b | 0 / 4 | 0 / 24 | 24 steps, about ") &&
                           Catch::Contains("at the rate of ts1 (same config and stage) |"));
  }
  REQUIRE(scored.size() == 4);  // each grid point once, no final job
  for (const auto& s : scored) CHECK_THAT(s, Catch::Contains("/grid_"));
  const auto choice1 = ex::recorded_grid_choice(preset, "ts1", -1);
  const auto choice2 = ex::recorded_grid_choice(preset, "ts2", -1);
  REQUIRE(choice1);
  REQUIRE(choice2);
  CHECK(choice1->chosen == 0);  // -lr lowest at lr 1e-3
  CHECK(choice2->chosen == 0);  // lr 1e-4
  // The grid points trained half the steps on the first seed; the finals the chosen point, every seed.
  const auto step_of = [&](const std::string& folder) {
    return dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("out/runs/" + folder))).step;
  };
  CHECK(step_of("ts1/grid_0") == 4);
  CHECK(step_of("ts1/grid_1") == 4);
  CHECK(step_of("ts2/grid_1") == 3);
  for (const int64_t seed : {0, 1}) {
    const auto config = ex::table_job_config(preset, ex::table_final_job("ts2", seed, -1));
    CHECK(config.seed == static_cast<uint64_t>(seed));
    CHECK(config.optim.lr == Approx(1e-4));
    CHECK(config.train.steps == 6);
    CHECK_THAT(config.train.init_from, Catch::Contains(fmt::format("ts1/seed_{}/", seed)));
    CHECK(step_of(fmt::format("ts1/seed_{}", seed)) == 8);
    CHECK(step_of(fmt::format("ts2/seed_{}", seed)) == 6);
  }
  // A chain is finished before the next is begun: seed 0's ts2 trained before seed 1's ts1.
  const auto written_at = [&](const std::string& folder) {
    return fs::last_write_time(dnd::train::latest_checkpoint_path(dir.file("out/runs/" + folder)));
  };
  CHECK(written_at("ts2/grid_1") < written_at("ts2/seed_0"));
  CHECK(written_at("ts2/seed_0") < written_at("ts1/seed_1"));
  // ts2's grid points start from ts1's final job of the first seed.
  CHECK_THAT(ex::table_job_config(preset, {"ts2", -1, 1, -1}).train.init_from, Catch::Contains("ts1/seed_0/"));
  // Two seeds give different weights.
  const auto w0 = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("out/runs/ts1/seed_0")));
  const auto w1 = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("out/runs/ts1/seed_1")));
  CHECK(dnd::testing::max_abs_diff(w0.model.begin()->second, w1.model.begin()->second) > 0);

  // The table evaluates only the final jobs (the choices are recorded: nothing is scored again) and writes
  // the rows per seed, the claim line and the grids.
  dnd::experiments::TableOptions options;
  options.quiet = true;
  const auto rows = ex::run_disk_table(preset, options);
  REQUIRE(rows.size() >= 2);
  CHECK(rows[0].test_scores.size() == 2);
  for (const int64_t seed : {0, 1}) {
    std::ifstream in(dir.file(fmt::format("out/rows/dnd_ts2/seed_{}/eval.json", seed)));
    const auto json = nlohmann::json::parse(in);
    CHECK_THAT(json["checkpoint"].get<std::string>(), Catch::Contains(fmt::format("ts2/seed_{}/", seed)));
  }
  CHECK_FALSE(fs::exists(dir.file("out/runs/ts1/grid_0/eval_test")));
  std::ifstream md_file(dir.file("out/table.md"));
  const std::string md((std::istreambuf_iterator<char>(md_file)), std::istreambuf_iterator<char>());
  CHECK_THAT(md, Catch::Contains("- DnD (ts2) < DnD (ts1) (test RMSE, px): difference"));
  CHECK_THAT(md, Catch::Contains("[optim.lr=1e-3]: val -0.0010 (chosen)"));
  // Beside each grid, the val score of its run's final jobs (here above the fake scorer's negative scores).
  CHECK_THAT(md, Catch::Contains(fmt::format("- final runs (all the steps, mean over 2 seed(s)): {:.4f}, above the "
                                             "chosen point's", rows[1].val_rmse)));
  const auto d = ex::paired_difference(rows[0].test_scores, rows[1].test_scores);
  CHECK_THAT(md, Catch::Contains(fmt::format("{:+.4f}, SE {:.4f}", d.mean, d.se)));
  // A claim may name a reference row the table adds itself: its scores, the same for each seed, pair with
  // every seed's.
  const auto dead = std::find_if(rows.begin(), rows.end(),
                                 [](const ex::DiskTableRow& r) { return r.name == "Process model (dead reckoning)"; });
  REQUIRE(dead != rows.end());
  REQUIRE(dead->test_scores.size() == 2);
  CHECK(dead->test_scores[0] == dead->test_scores[1]);
  const auto against_dead = ex::paired_difference(rows[0].test_scores, dead->test_scores);
  CHECK_THAT(md, Catch::Contains(fmt::format("- DnD (ts2) < Process model (dead reckoning) (test RMSE, px): "
                                             "difference {:+.4f}, SE {:.4f}",
                                             against_dead.mean, against_dead.se)));

  // A run folder trained with other settings is refused, never reused: here ts1's seed-1 run against a
  // preset that trains ts1 with more steps.
  auto longer = preset;
  longer.runs[0].overrides = {"train.steps=9"};
  CHECK_THROWS_WITH(ex::table_job_finished(longer, ex::table_final_job("ts1", 1, -1)),
                    Catch::Contains("trained with other settings") && Catch::Contains("steps: 8") &&
                        Catch::Contains("steps: 9"));
  CHECK(ex::table_job_finished(preset, ex::table_final_job("ts1", 1, -1)));

  // A changed grid is searched again: its recorded choice no longer counts.
  std::ofstream(dir.file("table.yaml"), std::ios::app) << "";
  auto changed = preset;
  changed.runs[0].grid[1] = {"optim.lr=5e-4"};
  CHECK_FALSE(ex::recorded_grid_choice(changed, "ts1", -1));

  // Each row's evaluation of each seed is recorded: the table continues from its progress files alone. With
  // every checkpoint gone nothing is needed or trained again and the table is the same to the last bit.
  const auto progress = ex::table_progress_files(preset);
  const auto listed = [&](const std::string& file) {
    return std::find(progress.begin(), progress.end(), dir.file("out/" + file)) != progress.end();
  };
  for (const std::string f : {"rows/dnd_ts2/seed_0/table_evaluation.json", "rows/dnd_ts1/seed_1/table_evaluation.json",
                              "runs/ts1/choice.json", "runs/ts2/choice.json", "runs/ts1/grid_1/val_score.json",
                              "runs/ts2/seed_1/train_seconds.txt", "runs/ts2/seed_1/metrics.csv"}) {
    INFO(f);
    CHECK(listed(f));
  }
  for (const auto& f : progress) CHECK(fs::path(f).extension() != ".pt");
  // A record's job config is read as this build reads configs: a key missing from it (one added to the config
  // since, at its default) leaves the record valid; another value of a key does not.
  {
    const auto record = dir.file("out/rows/dnd_ts2/seed_0/table_evaluation.json");
    std::ifstream in(record);
    const auto original = nlohmann::json::parse(in);
    in.close();
    const auto rewrite = [&](const std::string& from, const std::string& to) {
      auto j = original;
      auto yaml = j["made_from"]["job_config"].get<std::string>();
      const size_t at = yaml.find(from);
      REQUIRE(at != std::string::npos);
      yaml.replace(at, from.size(), to);
      j["made_from"]["job_config"] = yaml;
      std::ofstream(record) << j.dump(1);
    };
    const ex::TableRowSpec& ts2_row = preset.rows[0];
    REQUIRE(ts2_row.run == "ts2");
    rewrite("    kf_gate: 0\n", "");
    CHECK(ex::recorded_row_evaluation(preset, ts2_row, 0, -1));
    rewrite("    kf_gate: 0\n", "    kf_gate: 1\n");
    CHECK_FALSE(ex::recorded_row_evaluation(preset, ts2_row, 0, -1));
    std::ofstream(record) << original.dump(1);
    CHECK(ex::recorded_row_evaluation(preset, ts2_row, 0, -1));
  }
  // --prune-grid-checkpoints: every grid point's checkpoints go (their val scores stay), the final jobs' stay.
  CHECK_THAT(ex::prune_grid_checkpoints(preset), Catch::Contains("4 grid point checkpoint folder(s) removed"));
  for (const std::string run : {"ts1", "ts2"}) {
    for (const std::string point : {"grid_0", "grid_1"}) {
      CHECK_FALSE(fs::exists(dir.file("out/runs/" + run + "/" + point + "/checkpoints")));
      CHECK(fs::exists(dir.file("out/runs/" + run + "/" + point + "/val_score.json")));
    }
    CHECK(fs::exists(dir.file("out/runs/" + run + "/seed_1/checkpoints")));
  }
  CHECK(ex::needed_table_jobs(preset, preset.rows, {-1}).empty());
  CHECK_THAT(ex::prune_grid_checkpoints(preset), Catch::Contains("0 grid point checkpoint folder(s) removed"));
  for (const std::string run : {"ts1", "ts2"}) {
    for (const std::string job : {"grid_0", "grid_1", "seed_0", "seed_1"})
      fs::remove_all(dir.file("out/runs/" + run + "/" + job + "/checkpoints"));
  }
  CHECK(ex::needed_table_jobs(preset, preset.rows, {-1}).empty());
  CHECK_THAT(ex::table_status(preset, preset.rows), Catch::Contains("8 of 8 jobs finished, 42 of 42 steps done") &&
                                                        Catch::Contains("4 of 4 row evaluations recorded"));
  const auto resumed = ex::run_disk_table(preset, options);
  REQUIRE(resumed.size() == rows.size());
  for (size_t i = 0; i < rows.size(); ++i) {
    INFO(rows[i].name);
    CHECK(resumed[i].rmse == rows[i].rmse);
    CHECK(resumed[i].se == rows[i].se);
    CHECK(resumed[i].test_scores == rows[i].test_scores);
    CHECK(resumed[i].belief_visible.nll_sum == rows[i].belief_visible.nll_sum);
    CHECK(resumed[i].belief_occluded.inside == rows[i].belief_occluded.inside);
    CHECK(resumed[i].train_seconds == rows[i].train_seconds);
  }
  CHECK_FALSE(fs::exists(dir.file("out/runs/ts2/seed_0/checkpoints")));
  // What is recorded so far, as a table: the rows with every seed's evaluation recorded.
  fs::remove(dir.file("out/rows/dnd_ts1/seed_1/table_evaluation.json"));
  auto recorded_options = options;
  recorded_options.recorded_only = true;
  const auto part = ex::run_disk_table(preset, recorded_options);
  REQUIRE(part.size() == rows.size() - 1);  // without DnD (ts1)
  CHECK(part[0].name == "DnD (ts2)");
  CHECK(part[0].rmse == rows[0].rmse);
  std::ifstream part_file(dir.file("out/table.md"));
  const std::string part_md((std::istreambuf_iterator<char>(part_file)), std::istreambuf_iterator<char>());
  CHECK_THAT(part_md, Catch::Contains("recorded so far: 1 of 2 rows"));
  CHECK_FALSE(fs::exists(dir.file("out/runs/ts1/seed_1/checkpoints")));  // nothing trained
  CHECK(ex::needed_table_jobs(preset, preset.rows, {-1}).size() == 1);  // ts1/seed_1 again
  // A recorded evaluation counts only for the settings it was made with: with other belief samples every
  // final job is needed again (the grid choices still hold, so no grid point is).
  auto more_samples = preset;
  more_samples.belief_samples = preset.belief_samples + 1;
  std::vector<std::string> needed;
  for (const auto& job : ex::needed_table_jobs(more_samples, more_samples.rows, {-1})) needed.push_back(job.name());
  CHECK(needed == std::vector<std::string>{"ts1/seed_0", "ts1/seed_1", "ts2/seed_0", "ts2/seed_1"});
  CHECK_THAT(ex::table_status(more_samples, more_samples.rows), Catch::Contains("4 of 8 jobs finished, 14 of 42 steps done"));
}

TEST_CASE("table grids at the full budget: the chosen point is the final job, trained again where it is gone",
          "[table]") {
  dnd::testing::ScratchDir dir("table_alias");
  const auto smoke = dnd::testing::source_path("configs/disk/smoke_table.yaml");
  std::ofstream(dir.file("data.yaml")) << fmt::format("extends: {}\ndisk: {{data: {{dir: {}}}}}\n", smoke,
                                                      dir.file("data"));
  std::ofstream(dir.file("table.yaml")) << fmt::format(
      "table: {{name: alias, run_dir: {}, data: data.yaml, seeds: [0], grid_points: 2, grid_fraction: 0.5}}\n"
      "runs:\n"
      "  ts1: {{config: data.yaml, set: [train.steps=6], grid: [[optim.lr=1e-3], [optim.lr=3e-4]],\n"
      "        grid_fraction: 1}}\n"
      "rows:\n"
      "  - {{name: DnD (ts1), run: ts1}}\n",
      dir.file("out"));
  const auto preset = ex::load_table_preset(dir.file("table.yaml"));
  generate_table_data(preset);
  dnd::experiments::TableOptions options;
  options.quiet = true;
  const auto rows = ex::run_disk_table(preset, options);
  const auto choice = ex::recorded_grid_choice(preset, "ts1", -1);
  REQUIRE(choice);
  const auto chosen = dir.file(fmt::format("out/runs/ts1/grid_{}", choice->chosen));
  const auto weights = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(chosen)).model;
  // The run's own grid_fraction 1 overrides the table's 0.5: its points trained the full 6 steps, and a
  // choice made at another fraction counts for nothing.
  CHECK(dnd::load_checkpoint(dnd::train::latest_checkpoint_path(chosen)).step == 6);
  auto half = preset;
  half.runs[0].grid_fraction = 0;
  CHECK(half.run_grid_fraction("ts1") == 0.5);
  CHECK_FALSE(ex::recorded_grid_choice(half, "ts1", -1));
  // Pruning keeps the chosen point here: it is the final job.
  CHECK_THAT(ex::prune_grid_checkpoints(preset), Catch::Contains("1 grid point checkpoint folder(s) removed"));
  CHECK(fs::exists(chosen + "/checkpoints"));
  CHECK(ex::needed_table_jobs(preset, preset.rows, {-1}).empty());
  // Every checkpoint gone and the evaluation no longer valid (other belief samples): the chosen point is
  // needed and trained again, to the same weights, and the row's estimates are the same.
  fs::remove_all(dir.file("out/runs/ts1/grid_0/checkpoints"));
  fs::remove_all(dir.file("out/runs/ts1/grid_1/checkpoints"));
  auto more_samples = preset;
  more_samples.belief_samples = preset.belief_samples + 1;
  std::vector<std::string> needed;
  for (const auto& job : ex::needed_table_jobs(more_samples, more_samples.rows, {-1})) needed.push_back(job.name());
  CHECK(needed == std::vector<std::string>{fmt::format("ts1/grid_{}", choice->chosen), "ts1/seed_0"});
  const auto again = ex::run_disk_table(more_samples, options);
  const auto retrained = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(chosen)).model;
  for (const auto& [name, tensor] : weights) {
    INFO(name);
    CHECK(torch::equal(tensor, retrained.at(name)));
  }
  CHECK(again[0].rmse == rows[0].rmse);
  CHECK(again[0].test_scores == rows[0].test_scores);
  CHECK_FALSE(fs::exists(dir.file(fmt::format("out/runs/ts1/grid_{}/checkpoints", 1 - choice->chosen))));
}
