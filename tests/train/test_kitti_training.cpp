#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <sstream>
#include <tuple>

#include <nlohmann/json.hpp>

#include "datasets/kitti_generator.h"
#include "eval/kitti_eval.h"
#include "eval/kitti_probe.h"
#include "eval/plots.h"
#include "experiments/crossval.h"
#include "src/core/checkpoint.h"
#include "src/core/rng.h"
#include "src/filters/process_models.h"
#include "train/kitti_task.h"
#include "train/trainer.h"

namespace {

namespace fs = std::filesystem;

// The smoke config with its data and run folders under `root`.
std::vector<std::string> smoke_overrides(const std::string& root) {
  return {"kitti.data.dir=" + root + "/data", "kitti.crossval.run_dir=" + root + "/crossval",
          "train.run_dir=" + root + "/run"};
}

dnd::Config smoke_config(const std::string& root, const std::vector<std::string>& extra = {}) {
  auto overrides = smoke_overrides(root);
  overrides.insert(overrides.end(), extra.begin(), extra.end());
  return dnd::load_config(dnd::testing::source_path("configs/kitti/smoke.yaml"), overrides);
}

}  // namespace

TEST_CASE("kitti training: stages through the one trainer, resume, and a cross-validation fold",
          "[kitti][train]") {
  dnd::testing::ScratchDir dir("kitti_train");
  const std::string root = dir.path().string();
  const auto base = smoke_config(root);
  dnd::datasets::generate_kitti(base.kitti.generator, base.seed, base.kitti.data.dir, 1, true);

  SECTION("stage 0 learns the velocities: the head's loss falls by a margin") {
    const auto config = smoke_config(root, {"train.stage=0", "train.steps=300", "train.batch_size=32",
                                            "optim.lr=3e-3", "train.checkpoint_every=1000",
                                            "train.log_every=10"});
    dnd::train::KittiTask task(config);
    at::Generator g = dnd::make_cpu_generator(5);
    double before = 0;
    {
      torch::NoGradGuard no_grad;
      task.model().eval();
      for (int i = 0; i < 8; ++i) before += task.loss(g, {}).item<double>() / 8;
    }
    const auto outcome = dnd::train::run_training(config, task, 0, true);
    REQUIRE(outcome.finished);
    double after = 0;
    {
      torch::NoGradGuard no_grad;
      task.model().eval();
      for (int i = 0; i < 8; ++i) after += task.loss(g, {}).item<double>() / 8;
    }
    INFO("velocity-head MSE (normalised) before " << before << ", after " << after);
    CHECK(after < 0.7 * before);
    // The linear probe of the trained CNN's features on the fold's validation sequence: the features carry
    // the speed (below the training mean's error), the head reads it about as well as the probe, and the
    // JSON holds the printed numbers.
    const auto probe = dnd::eval::kitti_linear_probe(outcome.checkpoint_path, "val", false, {}, root + "/probe");
    INFO("v RMSE: probe " << probe.probe_v << ", head " << probe.head_v << ", mean " << probe.mean_v
                          << "; omega: probe " << probe.probe_omega << ", head " << probe.head_omega << ", mean "
                          << probe.mean_omega);
    CHECK(probe.train_samples > probe.eval_samples);
    CHECK(probe.feature_dim == config.model.kitti_cnn.feature_dim);
    CHECK(probe.probe_v < 0.8 * probe.mean_v);
    CHECK(probe.head_v < 0.8 * probe.mean_v);
    CHECK(probe.probe_v < 1.5 * probe.head_v);
    std::ifstream json_file(root + "/probe/linear_probe.json");
    const auto json = nlohmann::json::parse(json_file);
    CHECK(json.at("rmse_v_m_per_s").at("probe").get<double>() == probe.probe_v);
    CHECK(json.at("eval_samples").get<int64_t>() == probe.eval_samples);
    CHECK_THROWS_WITH(dnd::eval::kitti_linear_probe(outcome.checkpoint_path, "train", false, {}, ""),
                      Catch::Contains("test or val"));
  }

  SECTION("stage 3 resumes bit-for-bit after a stop") {
    const auto config = smoke_config(root, {"train.stage=3", "train.steps=4", "train.checkpoint_every=2"});
    const auto other = smoke_config(root, {"train.stage=3", "train.steps=4", "train.checkpoint_every=2",
                                           "train.run_dir=" + root + "/run_whole"});
    dnd::train::KittiTask interrupted(config);
    REQUIRE_FALSE(dnd::train::run_training(config, interrupted, 2, true).finished);
    dnd::train::KittiTask resumed(config);
    const auto a = dnd::train::run_training(config, resumed, 0, true);
    dnd::train::KittiTask whole(other);
    const auto b = dnd::train::run_training(other, whole, 0, true);
    REQUIRE(a.finished);
    REQUIRE(b.finished);
    const auto wa = dnd::load_checkpoint(a.checkpoint_path).model, wb = dnd::load_checkpoint(b.checkpoint_path).model;
    double diff = 0;
    for (const auto& [name, t] : wa) diff = std::max(diff, dnd::testing::max_abs_diff(t, wb.at(name)));
    CHECK(diff == 0.0);
    // the normalisation statistics travel with the weights and come from the training folds
    CHECK(wa.at("state_std")[3].item<double>() > 0.1);
    CHECK(wa.at("observation_mean")[0].item<double>() > 1.0);
  }

  SECTION("stage 3 with train.bptt_trains_encoder=false trains the U-Net and leaves the sensor CNN as it was") {
    // Largest change of the `prefix` weights between a fresh model and the raw weights after 3 BPTT steps.
    const auto change = [&](const std::string& trains_encoder, const std::string& prefix) {
      const auto config = smoke_config(root, {"train.stage=3", "train.steps=3", "train.checkpoint_every=3",
                                              "train.bptt_trains_encoder=" + trains_encoder,
                                              "train.run_dir=" + root + "/run_encoder_" + trains_encoder});
      dnd::train::KittiTask task(config);
      auto before = dnd::state_dict(task.model());
      for (auto& [name, t] : before) t = t.clone();  // state_dict shares the parameters' storage
      const auto after = dnd::load_checkpoint(dnd::train::run_training(config, task, 0, true).checkpoint_path).model;
      double largest = 0;
      for (const auto& [name, t] : before) {
        if (name.rfind(prefix, 0) == 0) largest = std::max(largest, dnd::testing::max_abs_diff(t, after.at(name)));
      }
      return largest;
    };
    CHECK(change("false", "sensor.") == 0.0);
    CHECK(change("false", "noise_pred_net.") > 1e-6);
    CHECK(change("true", "sensor.") > 1e-6);
  }

  SECTION("kitti.baseline.noise_init_from_residuals starts a baseline's Q and R at the training residuals") {
    // A trajectory the unicycle follows except that v gains 0.1 m/s and omega 0.02 rad/s at every step: the
    // residuals are exactly those increments (K units: omega in deg/s), the pose's zero.
    const double dt = 0.1;
    dnd::datasets::KittiTrajectory made;
    std::vector<torch::Tensor> states{torch::tensor({1.0f, 2.0f, 0.3f, 5.0f, 0.1f})};
    const auto increment = torch::tensor({0.0f, 0.0f, 0.0f, 0.1f, 0.02f});
    for (int i = 0; i < 30; ++i)
      states.push_back(dnd::filters::Unicycle(dt).predict(states.back().unsqueeze(0))[0] + increment);
    made.state = torch::stack(states);
    const auto rms = dnd::train::process_residual_rms({made}, dt);
    REQUIRE(rms.size() == 5);
    for (int d = 0; d < 3; ++d) CHECK(rms[d] == Approx(0.0).margin(1e-5));
    CHECK(rms[3] == Approx(0.1).epsilon(1e-4));
    CHECK(rms[4] == Approx(0.02 * 180.0 / M_PI).epsilon(1e-4));

    const auto config = smoke_config(root, {"kitti.method=dekf", "train.stage=3", "train.steps=1",
                                            "kitti.baseline.noise_init_from_residuals=true"});
    dnd::train::KittiTask task(config);
    REQUIRE(task.fit_before_training());
    auto& model = dynamic_cast<dnd::models::KittiModelImpl&>(task.model());
    const double floor = config.kitti.baseline.noise_floor;
    const auto q_expected = dnd::train::process_residual_rms(task.trajectories(), config.kitti.data.dt);
    for (int d = 0; d < 5; ++d) {
      const double b = model.heads->process_bias[d].item<double>();
      CHECK(std::sqrt(b * b + floor) == Approx(std::max(q_expected[d], std::sqrt(floor))).epsilon(1e-4));
    }
    // R against the sensor's error over every training sample (the fit draws 4096 of them with replacement).
    torch::NoGradGuard no_grad;
    model.eval();
    auto sum = torch::zeros({2}, torch::kFloat64);
    int64_t count = 0;
    for (const auto& t : task.trajectories()) {
      const auto z = model.denormalize_velocities(model.sensor->velocities(model.encode(t.observations(0, t.length()))));
      sum += (z - t.state.slice(1, 3, 5)).to(torch::kFloat64).pow(2).sum(0);
      count += t.length();
    }
    const auto r_all = (sum / static_cast<double>(count)).sqrt();
    for (int d = 0; d < 2; ++d) {
      const double b = model.heads->observation_bias[d].item<double>();
      const double k_unit = d == 0 ? 1.0 : 180.0 / M_PI;
      INFO("R dimension " << d << ": fitted std " << std::sqrt(b * b + floor) << ", every sample's RMS "
                          << r_all[d].item<double>() * k_unit);
      CHECK(std::sqrt(b * b + floor) == Approx(r_all[d].item<double>() * k_unit).epsilon(0.1));
    }
    // Kloss' constant start otherwise, and never for DnD or another stage.
    CHECK_FALSE(dnd::train::KittiTask(smoke_config(root, {"kitti.method=dekf", "train.stage=3"})).fit_before_training());
    CHECK_FALSE(dnd::train::KittiTask(smoke_config(root, {"train.stage=3", "kitti.baseline.noise_init_from_residuals=true"}))
                    .fit_before_training());
    CHECK_FALSE(dnd::train::KittiTask(smoke_config(root, {"kitti.method=dekf", "train.stage=0",
                                                          "kitti.baseline.noise_init_from_residuals=true"}))
                    .fit_before_training());
  }

  SECTION("a baseline's metrics rows report its noise models; they move, and the smoother's two losses differ") {
    // The columns after the trainer's own, from the last row of metrics.csv.
    auto last_row = [](const std::string& run_dir) {
      std::ifstream in(run_dir + "/metrics.csv");
      std::string header, line, last;
      std::getline(in, header);
      while (std::getline(in, line)) last = line;
      std::map<std::string, double> row;
      std::stringstream names(header), values(last);
      std::string name, value;
      while (std::getline(names, name, ',') && std::getline(values, value, ',')) row[name] = std::stod(value);
      return row;
    };
    auto train = [&](const std::string& name, const std::vector<std::string>& extra) {
      std::vector<std::string> overrides{"train.stage=3", "train.steps=20", "train.log_every=5", "optim.lr=1e-2",
                                         "train.run_dir=" + root + "/" + name};
      overrides.insert(overrides.end(), extra.begin(), extra.end());
      const auto config = smoke_config(root, overrides);
      auto task = std::make_unique<dnd::train::KittiTask>(config);
      const auto start = task->monitored_values();
      REQUIRE(dnd::train::run_training(config, *task, 0, true).finished);
      return std::make_tuple(start, task->monitored_values(), last_row(config.train.run_dir), config);
    };

    const auto [start, end, row, config] = train("dekf", {"kitti.method=dekf"});
    const std::vector<std::string> names{"r_std_v", "r_std_omega", "q_std_x", "q_std_y", "q_std_theta",
                                         "q_std_v", "q_std_omega", "r_weight_max", "q_weight_max"};
    REQUIRE(start.size() == names.size());
    for (size_t i = 0; i < names.size(); ++i) {
      INFO(names[i]);
      CHECK(start[i].first == names[i]);
      CHECK(end[i].first == names[i]);
      REQUIRE(row.count(names[i]) == 1);
      CHECK(row.at(names[i]) == Approx(end[i].second).epsilon(1e-5));  // the row after the last step
      CHECK(std::abs(end[i].second - start[i].second) > 1e-3);        // 20 Adam steps at 1e-2 move each
    }
    // The training plot gets a panel of them.
    dnd::eval::plot_training_curves(config.train.run_dir, "dekf");
    std::ifstream gp_file(config.train.run_dir + "/training.gp");
    const std::string gp((std::istreambuf_iterator<char>(gp_file)), std::istreambuf_iterator<char>());
    CHECK(gp.find("learned values the task reports") != std::string::npos);
    CHECK(gp.find("using 1:6 with lines lw 1.5 lc rgb") != std::string::npos);  // r_std_v, the 6th column
    CHECK(gp.find("title 'q_weight_max'") != std::string::npos);
    // Kloss' start: R's and Q's stds at their configured values, the heteroscedastic weights near zero.
    CHECK(start[0].second == Approx(config.kitti.baseline.r_init_std[0]).epsilon(1e-5));
    CHECK(start[3].second == Approx(config.kitti.baseline.q_init_std[1]).epsilon(1e-5));
    CHECK(start[7].second < 0.01);

    // The smoother's Vel and Pos losses from the same start and the same draws end on different noise models.
    const auto vel = std::get<1>(train("vel", {"kitti.method=smoother", "kitti.baseline.smoother_loss=vel"}));
    const auto pos = std::get<1>(train("pos", {"kitti.method=smoother", "kitti.baseline.smoother_loss=pos"}));
    REQUIRE(vel.size() == pos.size());
    double largest_difference = 0;
    for (size_t i = 0; i < vel.size(); ++i) {
      CHECK(vel[i].first == pos[i].first);
      largest_difference = std::max(largest_difference, std::abs(vel[i].second - pos[i].second));
    }
    CHECK(largest_difference > 1e-3);
    // No monitored values for DnD.
    CHECK(dnd::train::KittiTask(smoke_config(root, {"train.stage=1"})).monitored_values().empty());
  }

  SECTION("kitti.baseline.likelihood_pretrain_steps trains the dPF's likelihood alone to tell the truth from far values") {
    const auto config = smoke_config(root, {"kitti.method=dpf", "train.stage=3", "train.steps=60",
                                            "train.batch_size=32", "kitti.baseline.likelihood_pretrain_steps=60",
                                            "optim.lr=3e-3", "train.log_every=20", "train.checkpoint_every=1000",
                                            "train.run_dir=" + root + "/dpf_pretrain"});
    dnd::train::KittiTask task(config);
    // The pretraining loss on the same draws (the step count reset to 0), dropout off.
    const auto pretrain_loss = [&] {
      torch::NoGradGuard no_grad;
      task.model().eval();
      task.start_at(0);
      at::Generator g = dnd::make_cpu_generator(9);
      const double value = task.loss(g, {}).item<double>();
      task.model().train();
      return value;
    };
    std::map<std::string, torch::Tensor> start;
    for (const auto& p : task.model().named_parameters()) start[p.key()] = p.value().detach().clone();
    const double before = pretrain_loss();
    REQUIRE(dnd::train::run_training(config, task, 0, true).finished);
    const double after = pretrain_loss();
    INFO("pretraining loss before " << before << ", after " << after);
    // At the start both outputs are near 0: -log(max(l_good, 1e-6)) is large. After it, l_good is above 1 and
    // l_bad far below 0 (the loss's least value, -log 21 at the likelihood's floor of -20, is -3.04).
    CHECK(before > 2.0);
    CHECK(after < before - 4.0);
    bool likelihood_moved = false;
    for (const auto& p : task.model().named_parameters()) {
      INFO(p.key());
      if (p.key().rfind("filter.likelihood.", 0) == 0) {
        likelihood_moved = likelihood_moved || !torch::equal(p.value(), start.at(p.key()));
      } else {
        CHECK(torch::equal(p.value(), start.at(p.key())));  // the sensor and the process model do not train
      }
    }
    CHECK(likelihood_moved);
  }

  SECTION("a cross-validation fold trains its stage chain, evaluates every method and is then skipped") {
    dnd::experiments::CrossvalOptions options;
    options.config_path = dnd::testing::source_path("configs/kitti/smoke.yaml");
    options.overrides = smoke_overrides(root);
    options.overrides.insert(options.overrides.end(), {"train.eval_every=3", "train.eval_max=0"});
    options.quiet = true;
    const auto result = dnd::experiments::run_crossval_fold(options, 1);
    CHECK(result.fold == 1);
    CHECK(result.test_sequence == "02");
    REQUIRE(result.methods.size() == 5);  // dead reckoning, sensor alone, DnD after stages 1, 2, 3
    CHECK(result.methods[0].method.find("dead reckoning") != std::string::npos);
    CHECK(result.methods[4].method == "DnD (2L, K = 4, after stage 3)");
    // 40 frames -> 38 samples -> 1 window of 20 per trajectory, 4 trajectories (2 cameras x mirror)
    CHECK(result.methods[1].windows == 4);
    for (const auto& m : result.methods) CHECK(std::isfinite(m.m_per_m));
    const fs::path fold = fs::path(root) / "crossval" / "fold_1";
    CHECK(fs::exists(fold / "windows.csv"));
    CHECK(fs::exists(fold / "trajectories.png"));
    // The evaluation during training at the last step of a stage (EMA weights, all windows, the same noise)
    // is the evaluation of that stage on the fold's validation sequence (03 for fold 1): the sensor alone
    // after stage 0, DnD after stage 2.
    const auto last_progress_row = [&](const std::string& stage) {
      std::ifstream progress(fold / stage / "eval_progress.csv");
      std::string header, row, line;
      std::getline(progress, header);
      while (std::getline(progress, line)) row = line;
      CHECK(header == "step,val_m_per_m,val_deg_per_m");
      return row;
    };
    const auto sensor_row = last_progress_row("stage_0"), dnd_row = last_progress_row("stage_2");
    REQUIRE(sensor_row.rfind("3,", 0) == 0);
    REQUIRE(dnd_row.rfind("3,", 0) == 0);
    const auto stage_config = dnd::experiments::crossval_stage_config(options, 1, 2);
    const auto val = dnd::eval::evaluate_kitti_fold(
        stage_config, dnd::train::latest_checkpoint_path((fold / "stage_0").string()),
        {{"DnD", dnd::train::latest_checkpoint_path((fold / "stage_2").string())}}, false, "", "val");
    CHECK(val.test_sequence == "03");
    CHECK(std::stod(sensor_row.substr(2)) == Approx(val.methods[1].m_per_m).epsilon(1e-5));
    CHECK(std::stod(dnd_row.substr(2)) == Approx(val.methods[2].m_per_m).epsilon(1e-5));
    CHECK(val.methods[1].m_per_m != Approx(result.methods[1].m_per_m).epsilon(1e-3));  // not the test sequence
    CHECK_FALSE(fs::exists(fold / "stage_3" / "eval_progress.csv"));  // 2 steps, eval_every 3
    // `dnd eval CKPT --split val [overrides]`: the same score, and overrides reach the fold's settings.
    const std::string stage_2 = dnd::train::latest_checkpoint_path((fold / "stage_2").string());
    const auto same = dnd::eval::evaluate_kitti_checkpoint(stage_2, false, (fold / "eval_same").string(), "val").first;
    CHECK(same.methods.back().m_per_m == Approx(val.methods[2].m_per_m).epsilon(1e-5));
    const auto shorter = dnd::eval::evaluate_kitti_checkpoint(stage_2, false, (fold / "eval_short").string(), "val",
                                                              {"kitti.data.eval_window=10"})
                             .first;
    CHECK(shorter.methods.back().windows > same.methods.back().windows);

    const auto stamp = fs::last_write_time(fold / "result.json");
    const auto again = dnd::experiments::run_crossval_fold(options, 1);
    CHECK(fs::last_write_time(fold / "result.json") == stamp);
    CHECK(again.methods[2].m_per_m == Approx(result.methods[2].m_per_m).epsilon(1e-6));
    // Under other settings the fold's result is refused with the difference, never reused.
    auto other = options;
    other.overrides.push_back("optim.warmup_steps=7");
    CHECK_THROWS_WITH(dnd::experiments::run_crossval_fold(other, 1),
                      Catch::Contains("came from other settings") && Catch::Contains("warmup_steps: 7") &&
                          Catch::Contains("fold_1"));
    // Without the result, the stages trained under the old settings are refused the same way.
    fs::rename(fold / "result.json", fold / "result.json.kept");
    CHECK_THROWS_WITH(dnd::experiments::run_crossval_fold(other, 1),
                      Catch::Contains("fold 1 stage 0") && Catch::Contains("trained with other settings") &&
                          Catch::Contains("warmup_steps: 7"));
    fs::rename(fold / "result.json.kept", fold / "result.json");
    std::ifstream csv(fold / "windows.csv");
    int lines = 0;
    for (std::string line; std::getline(csv, line);) ++lines;
    CHECK(lines == 1 + 5 * 4);
  }
}
