#include "tests/test_support.h"

#include <torch/torch.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "experiments/tasks.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/filters/filter.h"
#include "src/core/rng.h"
#include "src/core/run_lock.h"
#include "train/toy_task.h"
#include "train/trainer.h"

namespace {

dnd::Config toy_config(const std::string& run_dir, std::vector<std::string> overrides = {}) {
  overrides.push_back("train.run_dir=" + run_dir);
  return dnd::load_config(dnd::testing::source_path("configs/toy/default.yaml"), overrides);
}

int count_lines(const std::string& path) {
  std::ifstream in(path);
  int n = 0;
  for (std::string line; std::getline(in, line);) ++n;
  return n;
}

}  // namespace

TEST_CASE("DiffusionUpdate learns a bimodal conditional distribution: mean, std and modes match",
          "[train][learning]") {
  // configs/toy/default.yaml: x | c = 0.4 c +- 0.4 + 0.08 n, so E[x|c] = 0.4 c and Std[x|c] = sqrt(0.4^2 +
  // 0.08^2) = 0.408 at every c. Tolerances (2000 samples per condition, standard error of the mean 0.009):
  // |mean error| <= 0.05, std within 15 %, and at least 80 % of the samples within 2 mode_std of a mode.
  dnd::testing::ScratchDir dir("learning");
  const auto config = toy_config(dir.path().string(), {"train.steps=1200", "train.log_every=100"});
  dnd::train::ToyTask task(config);
  const auto outcome = dnd::train::run_training(
      config, task, 0, /*quiet=*/true, {}, [&](torch::nn::Module& model, at::Generator& generator) {
        return dnd::train::toy_moment_rows(model, config, generator);
      });
  REQUIRE(outcome.finished);
  REQUIRE(outcome.evaluation.size() == 3);
  for (const auto& row : outcome.evaluation) {
    std::map<std::string, double> m(row.begin(), row.end());
    INFO("c = " << m["cond"] << ": mean " << m["mean"] << " (true " << m["true_mean"] << "), std " << m["std"]
                << " (true " << m["true_std"] << "), on a mode " << m["mode_fraction"]);
    CHECK(std::abs(m["mean"] - m["true_mean"]) <= 0.05);
    CHECK(std::abs(m["std"] / m["true_std"] - 1.0) <= 0.15);
    CHECK(m["mode_fraction"] >= 0.80);
  }
  // The untrained model fails the same checks (its samples do not sit on the modes), so they can fail.
  dnd::train::ToyTask untrained(config);
  at::Generator g = dnd::make_cpu_generator(1);
  for (const auto& m : dnd::train::sample_moments(untrained.update(), config, g))
    CHECK(m.mode_fraction < 0.6);

  SECTION("metrics rows and the evaluation rebuilt from the checkpoint alone") {
    CHECK(count_lines(dir.file("metrics.csv")) == 1 + 12);  // header + one row per 100 steps
    CHECK(count_lines(dir.file("eval.csv")) == 1 + 3);
    const auto e = dnd::experiments::evaluate_toy_checkpoint(outcome.checkpoint_path, false);
    CHECK(e.step == 1200);
    REQUIRE(e.rows.size() == 3);
    // Same weights (EMA) and the same evaluation seed: the same numbers as the trainer's final evaluation.
    for (size_t i = 0; i < 3; ++i) {
      for (size_t j = 0; j < e.rows[i].size(); ++j)
        CHECK(e.rows[i][j].second == outcome.evaluation[i][j].second);
    }
  }
}

TEST_CASE("trainer: a stopped run resumes bit for bit", "[train][resume]") {
  dnd::testing::ScratchDir dir("resume");
  const std::vector<std::string> small{"train.steps=24",
                                       "train.batch_size=16",
                                       "train.log_every=4",
                                       "train.checkpoint_every=100",
                                       "model.unet.down_dims=[8,16]",
                                       "model.unet.step_embed_dim=8",
                                       "optim.warmup_steps=4"};
  auto straight_overrides = small, resumed_overrides = small;
  const auto straight_config = toy_config(dir.file("straight"), straight_overrides);
  const auto resumed_config = toy_config(dir.file("resumed"), resumed_overrides);

  dnd::train::ToyTask straight(straight_config);
  dnd::train::run_training(straight_config, straight, 0, true);

  {
    dnd::train::ToyTask first_half(resumed_config);
    const auto stopped = dnd::train::run_training(resumed_config, first_half, 10, true);
    CHECK_FALSE(stopped.finished);
    CHECK(stopped.steps_done == 10);
  }
  // A process killed after its last checkpoint (step 10) had already logged step 12: the resumed run logs
  // step 12 again, and the stale row goes. One killed while writing a checkpoint left its temporary file.
  // Its PIDs are of processes that are gone (beyond the kernel's pid_max); a live writer's file stays.
  std::ofstream(dir.file("resumed/checkpoints/latest.pt.tmp.99999999")) << "half a checkpoint";
  std::ofstream(dir.file("resumed/metrics.csv.tmp.99999998")) << "half a row";
  std::filesystem::create_directories(dir.file("resumed/eval_test/plots"));
  std::ofstream(dir.file("resumed/eval_test/plots/traj.png.tmp.99999997")) << "half a plot";
  const std::string live = dir.file("resumed/eval_test/plots/other.png.tmp." + std::to_string(::getpid()));
  std::ofstream(live) << "being written";
  {
    std::ofstream(dir.file("resumed/metrics.csv"), std::ios::app) << "12,9.5,0.001,1.0,100.0\n13,9.4";
    std::ofstream(dir.file("resumed/metrics.jsonl"), std::ios::app)
        << "{\"step\": 12, \"loss\": 9.5, \"lr\": 0.001, \"grad_norm\": 1, \"samples_per_s\": 100}\n"
        << "{\"step\": 13, \"lo";  // cut off by the stop
  }
  dnd::train::ToyTask second_half(resumed_config);  // a new process would start exactly like this
  const auto done = dnd::train::run_training(resumed_config, second_half, 0, true);
  CHECK(done.finished);
  CHECK(done.steps_done == 24);
  CHECK_FALSE(std::filesystem::exists(dir.file("resumed/checkpoints/latest.pt.tmp.99999999")));
  CHECK_FALSE(std::filesystem::exists(dir.file("resumed/metrics.csv.tmp.99999998")));
  CHECK_FALSE(std::filesystem::exists(dir.file("resumed/eval_test/plots/traj.png.tmp.99999997")));
  CHECK(std::filesystem::exists(live));

  const auto a = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("straight")));
  const auto b = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("resumed")));
  REQUIRE(a.model.size() == b.model.size());
  double max_diff = 0.0;
  for (const auto& [name, t] : a.model)
    max_diff = std::max(max_diff, dnd::testing::max_abs_diff(t, b.model.at(name)));
  for (const auto& [name, t] : a.ema)
    max_diff = std::max(max_diff, dnd::testing::max_abs_diff(t, b.ema.at(name)));
  CHECK(max_diff == 0.0);
  // The resumed run appends below the first half: rows at steps 4, 8, 10 (the stop), 12, 16, 20, 24.
  CHECK(count_lines(dir.file("resumed/metrics.csv")) == 1 + 7);
  CHECK(count_lines(dir.file("resumed/metrics.jsonl")) == 7);
  std::ifstream rows(dir.file("resumed/metrics.csv"));
  for (std::string line; std::getline(rows, line);) {
    CHECK(line.find(",9.5,") == std::string::npos);
    CHECK(line.rfind("13,", 0) == std::string::npos);  // the cut-off row is gone
  }
  std::ifstream json_rows(dir.file("resumed/metrics.jsonl"));
  for (std::string line; std::getline(json_rows, line);) CHECK(line.back() == '}');

  // A run killed before its first checkpoint starts from step 0 again: the rows it had logged go, so that
  // every step is logged once.
  const auto fresh_config = toy_config(dir.file("fresh"), small);
  std::filesystem::create_directories(dir.file("fresh"));
  std::ofstream(dir.file("fresh/metrics.csv")) << "step,loss,lr,grad_norm,samples_per_s\n4,9.5,0.001,1.0,100.0\n";
  dnd::train::ToyTask fresh(fresh_config);
  dnd::train::run_training(fresh_config, fresh, 0, true);
  CHECK(count_lines(dir.file("fresh/metrics.csv")) == 1 + 6);  // steps 4 ... 24 once each
}

namespace {

// x_t = x_{t-1} + observation: enough to check that Filter::run equals reset + repeated step.
class SummingFilter : public dnd::filters::Filter {
 public:
  std::string name() const override { return "summing"; }
  void reset(const torch::Tensor& initial_state) override { state_ = initial_state.clone(); }
  dnd::filters::Belief step(const torch::Tensor& observation) override {
    state_ = state_ + observation;
    return {state_};
  }

 private:
  torch::Tensor state_;
};

}  // namespace

TEST_CASE("Filter::run is reset followed by one step per time index", "[filter]") {
  SummingFilter filter;
  const auto obs = torch::arange(6.0).view({3, 1, 2});  // T=3, B=1, D=2
  const auto out = filter.run(obs, torch::ones({1, 2}));
  REQUIRE(out.sizes() == torch::IntArrayRef({3, 1, 2}));
  CHECK(out[2][0][0].item<double>() == 1 + 0 + 2 + 4);
  CHECK(out[2][0][1].item<double>() == 1 + 1 + 3 + 5);
  CHECK_THROWS_WITH(filter.run(torch::ones({3}), torch::ones({1, 2})), Catch::Contains("(T, B, ...)"));
}

TEST_CASE("trainer: a second training of the same run folder fails at once, naming the holder", "[train]") {
  dnd::testing::ScratchDir dir("run_lock");
  const auto config = dnd::load_config(dnd::testing::source_path("configs/toy/smoke.yaml"),
                                       {"train.run_dir=" + dir.file("run")});
  std::filesystem::create_directories(dir.file("run"));
  {
    const dnd::RunLock holder(dir.file("run"));  // as another `dnd train` on that folder would hold it
    dnd::train::ToyTask task(config);
    CHECK_THROWS_WITH(dnd::train::run_training(config, task, 0, true),
                      Catch::Contains("in use by another training") &&
                          Catch::Contains("pid " + std::to_string(::getpid())));
    CHECK_FALSE(std::filesystem::exists(dir.file("run/checkpoints/latest.pt")));  // nothing was written
  }
  dnd::train::ToyTask task(config);  // released: the run goes ahead
  CHECK(dnd::train::run_training(config, task, 0, true).finished);
}

TEST_CASE("trainer: optim.lr_scales per parameter group; a non-finite step is refused before the optimiser",
          "[train]") {
  dnd::testing::ScratchDir dir("lr_scales");
  const auto smoke = dnd::testing::source_path("configs/toy/smoke.yaml");
  const auto config_for = [&](const std::string& run, std::vector<std::string> overrides) {
    overrides.push_back("train.run_dir=" + dir.file(run));
    overrides.push_back("train.checkpoint_every=1");
    return dnd::load_config(smoke, overrides);
  };
  SECTION("entries are checked") {
    CHECK_THROWS_WITH(config_for("x", {"optim.lr_scales=[vision_encoder]"}), Catch::Contains("PREFIX=SCALE"));
    CHECK_THROWS_WITH(config_for("x", {"optim.lr_scales=[a=-1]"}), Catch::Contains("SCALE must be finite and >= 0"));
    CHECK_THROWS_WITH(config_for("x", {"optim.lr_scales=[a=1@x]"}), Catch::Contains("PREFIX=SCALE@STEPS"));
    const auto parsed = config_for("x", {"optim.lr_scales=[a.b=0.5@20, c=0]"}).optim.parsed_lr_scales();
    REQUIRE(parsed.size() == 2);
    CHECK(parsed[0].prefix == "a.b");
    CHECK(parsed[0].scale == 0.5);
    CHECK(parsed[0].until == 20);
    CHECK(parsed[1].until == 0);
    const auto unknown = config_for("unknown", {"optim.lr_scales=[no_such_module=0]", "train.steps=1"});
    dnd::train::ToyTask task(unknown);
    CHECK_THROWS_WITH(dnd::train::run_training(unknown, task, 0, true), Catch::Contains("no_such_module"));
  }
  SECTION("a scale of 0 freezes the named parameters, for STEPS steps where given") {
    const auto base = config_for("base", {"train.steps=2"});
    dnd::train::ToyTask base_task(base);
    REQUIRE(dnd::train::run_training(base, base_task, 0, true).finished);
    const auto start = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("base")));
    // The prefix: the first parameter's name up to its last dot (a module of the toy model).
    const auto first = start.model.begin()->first;
    const auto prefix = first.substr(0, first.rfind('.'));
    const auto trained = [&](const std::string& run, const std::string& scale) {
      const auto config = config_for(run, {"train.steps=3", "train.init_from=" + dnd::train::latest_checkpoint_path(dir.file("base")),
                                           "optim.lr_scales=[" + prefix + "=" + scale + "]"});
      dnd::train::ToyTask task(config);
      REQUIRE(dnd::train::run_training(config, task, 0, true).finished);
      return dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file(run))).model;
    };
    const auto frozen = trained("frozen", "0");
    const auto thawed = trained("thawed", "0@2");
    int64_t named = 0, others_moved = 0;
    for (const auto& [name, value] : start.model) {
      if (name.rfind(prefix, 0) == 0) {
        ++named;
        CHECK(dnd::testing::max_abs_diff(frozen.at(name), value) == 0);
        CHECK(dnd::testing::max_abs_diff(thawed.at(name), value) > 0);  // step 3 trains them
      } else {
        others_moved += dnd::testing::max_abs_diff(frozen.at(name), value) > 0;
      }
    }
    CHECK(named > 0);
    CHECK(others_moved > 0);
  }
  SECTION("a loss that is not finite stops the run before the step") {
    const auto config = config_for("nan", {"train.steps=6", "optim.lr=1e30"});
    dnd::train::ToyTask task(config);
    CHECK_THROWS_WITH(dnd::train::run_training(config, task, 0, true), Catch::Contains("the step is not taken"));
    // Every checkpoint written holds finite weights.
    const auto last = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("nan")));
    for (const auto& [name, value] : last.model) CHECK(torch::isfinite(value).all().item<bool>());
  }
}
