#include "tests/test_support.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "datasets/disk_dataset.h"
#include "datasets/disk_generator.h"
#include "experiments/disk_table.h"
#include "models/disk_model.h"
#include "src/core/checkpoint.h"
#include "src/filters/disk_kalman_filter.h"
#include "src/filters/disk_methods.h"
#include "src/filters/kitti_methods.h"
#include "train/trainer.h"

TEST_CASE("dnd table: a 2-row smoke table trains, evaluates, writes its files and continues where it stopped",
          "[table]") {
  dnd::testing::ScratchDir dir("disk_table");
  const auto smoke = dnd::testing::source_path("configs/disk/smoke_table.yaml");
  std::ofstream(dir.file("data.yaml")) << fmt::format("extends: {}\ndisk: {{data: {{dir: {}}}}}\n", smoke,
                                                      dir.file("data"));
  std::ofstream(dir.file("table.yaml")) << fmt::format(
      "table: {{name: two rows, run_dir: {}, data: data.yaml}}\n"
      "runs:\n"
      "  ts1: {{config: data.yaml}}\n"
      "  ts2: {{config: data.yaml, after: ts1, set: [train.stage=2]}}\n"
      "  pkf: {{config: data.yaml, set: [disk.method=piecewise_kf, disk.use_prediction=false, "
      "model.vint.context_size=3]}}\n"
      "rows:\n"
      "  - {{name: DnD (ts2), run: ts2, paper: 0.712 ± 0.051}}\n"
      "  - {{name: Piecewise KF, run: pkf, paper: 1.483 ± 0.102}}\n"
      "  - {{name: DnD (ts1), run: ts1}}\n",
      dir.file("out"));
  REQUIRE(dnd::experiments::is_table_preset(dir.file("table.yaml")));
  const auto preset = dnd::experiments::load_table_preset(dir.file("table.yaml"));
  const auto data = dnd::load_config(preset.data_config);
  for (const std::string split : {"train", "val", "test"}) {
    const auto& g = data.disk.generator;
    const int64_t n = split == "train" ? g.train_sequences : split == "val" ? g.validation_sequences : g.test_sequences;
    dnd::datasets::generate_disk_split(g, data.seed, data.disk.data.dir, split, n, 1, true);
  }
  dnd::experiments::TableOptions options;
  options.rows = {"DnD (ts2)", "Piecewise KF"};
  options.quiet = true;
  const auto rows = dnd::experiments::run_disk_table(preset, options);
  REQUIRE(rows.size() == 4);  // the two rows, dead reckoning, the occlusion reference
  CHECK(rows[0].name == "DnD (ts2)");
  CHECK(rows[1].name == "Piecewise KF");
  CHECK(rows[2].name == "Process model (dead reckoning)");
  for (const auto& r : rows) CHECK(std::isfinite(r.rmse));
  CHECK(rows[0].parameters > 0);
  CHECK(rows[0].train_seconds > 0);  // ts1 + ts2, both trained here
  CHECK(std::filesystem::exists(dir.file("out/runs/ts1/checkpoints/latest.pt")));
  CHECK_FALSE(std::filesystem::exists(dir.file("out/rows/dnd_ts1")));  // not selected, not evaluated

  // table.json carries the same numbers.
  std::ifstream json_file(dir.file("out/table.json"));
  const auto json = nlohmann::json::parse(json_file);
  REQUIRE(json["rows"].size() == 4);
  CHECK(json["rows"][1]["name"] == "Piecewise KF");
  CHECK(json["rows"][1]["rmse_px"].get<double>() == Approx(rows[1].rmse));
  CHECK(json["rows"][0]["paper"] == "0.712 ± 0.051");
  for (const char* f : {"out/table.md", "out/table.csv", "out/table_bars.gp", "out/table_bars.csv"}) {
    CHECK(std::filesystem::exists(dir.file(f)));
  }

  // Each learned row and both references also carry their val-split RMSE (the smoke data has a val split).
  for (const auto& r : rows) CHECK(std::isfinite(r.val_rmse));
  CHECK(json["rows"][0]["val_rmse_px"].get<double>() == Approx(rows[0].val_rmse));

  // The plots: data and script beside every PNG, which is drawn where gnuplot is installed. The overlay of a
  // test trajectory holds the truth and every row's estimates, the same numbers as the rows' frames.csv.
  const bool gnuplot = std::system("command -v gnuplot > /dev/null 2>&1") == 0;
  for (const std::string f : {"out/trajectories/trajectory_000", "out/runs/ts1/training", "out/table_bars",
                              "out/rows/dnd_ts2/plots/trajectory_000"}) {
    CHECK(std::filesystem::exists(dir.file(f + ".gp")));
    if (gnuplot) CHECK(std::filesystem::exists(dir.file(f + ".png")));
  }
  std::ifstream overlay(dir.file("out/trajectories/trajectory_000.csv"));
  std::ifstream row_frames(dir.file("out/rows/dnd_ts2/frames.csv"));
  std::string overlay_header, overlay_first, frames_header, frames_first;
  std::getline(overlay, overlay_header);
  std::getline(overlay, overlay_first);
  std::getline(row_frames, frames_header);
  std::getline(row_frames, frames_first);
  CHECK(overlay_header == "t,occluded,truth_x,truth_y,dnd_ts2_x,dnd_ts2_y,piecewise_kf_x,piecewise_kf_y");
  // frames.csv: trajectory,t,truth_x,truth_y,estimate_x,estimate_y,occluded; the overlay: t,occluded,truth,rows.
  std::vector<double> overlay_values, frame_values;
  for (auto [line, out] : {std::pair<std::string*, std::vector<double>*>{&overlay_first, &overlay_values},
                           {&frames_first, &frame_values}}) {
    std::stringstream ss(*line);
    for (std::string field; std::getline(ss, field, ',');) out->push_back(std::stod(field));
  }
  REQUIRE(overlay_values.size() == 8);
  REQUIRE(frame_values.size() == 7);
  CHECK(overlay_values[0] == frame_values[1]);                   // t
  CHECK(overlay_values[2] == Approx(frame_values[2]).margin(1e-3));  // truth x
  CHECK(overlay_values[4] == Approx(frame_values[4]).margin(1e-3));  // DnD (ts2)'s x estimate
  CHECK(overlay_values[5] == Approx(frame_values[5]).margin(1e-3));

  // The Piecewise KF's R is the second moment of its sensor's errors on the val split: the estimates of its
  // sensor alone are the sensor's observations.
  const auto pkf_path = dnd::train::latest_checkpoint_path(dir.file("out/runs/pkf"));
  const auto pkf = dnd::load_checkpoint(pkf_path);
  const auto sensor_config = dnd::parse_config(pkf.config_yaml, pkf_path);
  const auto sensor = dnd::filters::make_disk_filter("sensor", sensor_config, &pkf, false, 0);
  const dnd::datasets::DiskSequenceReader val(sensor_config.disk.data.dir, "val");
  auto moment = torch::zeros({2, 2}, torch::kFloat64);
  int64_t count = 0;
  for (int64_t i = 0; i < val.size(); ++i) {
    const auto t = val.load(i);
    const int64_t t0 = sensor->first_time();
    const auto z = sensor->run(t.frames.unsqueeze(1), torch::cat({t.position[t0], t.velocity[t0]}).unsqueeze(0));
    const auto e = (z.slice(0, t0).select(1, 0) - t.position.slice(0, t0)).to(torch::kFloat64);
    moment += torch::matmul(e.t(), e);
    count += e.size(0);
  }
  CHECK(dnd::testing::max_abs_diff(pkf.extra.at("measurement_covariance"), moment / static_cast<double>(count)) <
        1e-3 * (moment / static_cast<double>(count)).abs().max().item<double>());
  CHECK(pkf.extra.at("process_covariance").sizes() == torch::IntArrayRef({4, 4}));
  // With disk.baseline.pkf_fit_visible_only R is the moment over the frames where the target is visible.
  {
    auto visible_config = sensor_config;
    visible_config.disk.baseline.pkf_fit_visible_only = true;
    auto model = dnd::filters::make_disk_model(visible_config);
    dnd::load_checkpoint_weights(*model, pkf, false, pkf_path);
    auto visible_moment = torch::zeros({2, 2}, torch::kFloat64);
    int64_t visible = 0;
    for (int64_t i = 0; i < val.size(); ++i) {
      const auto t = val.load(i);
      const int64_t t0 = sensor->first_time();
      const auto z = sensor->run(t.frames.unsqueeze(1), torch::cat({t.position[t0], t.velocity[t0]}).unsqueeze(0));
      const auto e = (z.slice(0, t0).select(1, 0) - t.position.slice(0, t0)).to(torch::kFloat64);
      const auto rows = t.occluded.slice(0, t0).to(torch::kBool).logical_not().nonzero().view(-1);
      const auto ev = e.index_select(0, rows);
      visible_moment += torch::matmul(ev.t(), ev);
      visible += ev.size(0);
    }
    REQUIRE(visible > 0);
    const auto fitted = dnd::filters::fit_piecewise_noise(model, visible_config);
    const auto expected = visible_moment / static_cast<double>(visible);
    CHECK(dnd::testing::max_abs_diff(fitted.at("measurement_covariance"), expected) <
          1e-3 * expected.abs().max().item<double>());
  }

  // A second call trains nothing (the checkpoints stay as they are) and gives the same table.
  const auto written = std::filesystem::last_write_time(pkf_path);
  const auto again = dnd::experiments::run_disk_table(preset, options);
  CHECK(std::filesystem::last_write_time(pkf_path) == written);
  CHECK(again[0].rmse == rows[0].rmse);
  CHECK(again[1].rmse == rows[1].rmse);
  CHECK_THROWS_WITH(dnd::experiments::run_disk_table(preset, {{"LSTM"}, 0, -1, true}), Catch::Contains("no row named 'LSTM'"));
}

TEST_CASE("table presets: a row's filter and evaluation settings are checked against its run when loaded",
          "[table]") {
  dnd::testing::ScratchDir dir("table_rows");
  const auto smoke = dnd::testing::source_path("configs/disk/smoke_table.yaml");
  const auto preset_with = [&](const std::string& row) {
    std::ofstream(dir.file("table.yaml")) << fmt::format(
        "table: {{name: rows, run_dir: {}, data: {}}}\n"
        "runs:\n"
        "  ts1: {{config: {}}}\n"
        "  wo: {{config: {}, set: [disk.method=vint, disk.use_prediction=false, model.vint.context_size=3]}}\n"
        "rows:\n"
        "  - {}\n",
        dir.file("out"), smoke, smoke, smoke, row);
    return dir.file("table.yaml");
  };
  // Rows that fit their runs load (nothing is trained to check them).
  CHECK(dnd::experiments::load_table_preset(preset_with("{name: Sensor alone, run: wo, filter: sensor}")).rows.size() ==
        1);
  CHECK(dnd::experiments::load_table_preset(preset_with("{name: DnD, run: ts1, filter: dnd}")).rows.size() == 1);
  // A method's filter on another method's run, the sensor alone of a model without a frames-only head, an
  // unknown filter and a wrong evaluation setting are refused, naming the row.
  CHECK_THROWS_WITH(dnd::experiments::load_table_preset(preset_with("{name: Backprop KF, run: wo, filter: backprop_kf}")),
                    Catch::Contains("row 'Backprop KF'") && Catch::Contains("disk.method vint"));
  CHECK_THROWS_WITH(dnd::experiments::load_table_preset(preset_with("{name: S, run: ts1, filter: sensor}")),
                    Catch::Contains("row 'S'") && Catch::Contains("frames only"));
  CHECK_THROWS_WITH(dnd::experiments::load_table_preset(preset_with("{name: K, run: ts1, filter: kalman}")),
                    Catch::Contains("no filter 'kalman'"));
  CHECK_THROWS_WITH(
      dnd::experiments::load_table_preset(preset_with("{name: G, run: ts1, set: [disk.eval_prior_from_truht=true]}")),
      Catch::Contains("row 'G'") && Catch::Contains("eval_prior_from_truht"));
}
