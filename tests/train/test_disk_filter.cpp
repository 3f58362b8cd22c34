#include "tests/test_support.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <fstream>
#include <sstream>

#include "datasets/disk_dataset.h"
#include "datasets/disk_generator.h"
#include "eval/disk_eval.h"
#include "eval/periodic_eval.h"
#include "src/core/core_team.h"
#include "src/core/rng.h"
#include "src/filters/disk_dnd_filter.h"
#include "src/filters/disk_methods.h"
#include "train/disk_task.h"
#include "train/trainer.h"

namespace {

dnd::Config smoke_config(const std::string& root, const std::vector<std::string>& extra = {}) {
  std::vector<std::string> overrides{"disk.data.dir=" + root + "/data", "train.run_dir=" + root + "/run"};
  overrides.insert(overrides.end(), extra.begin(), extra.end());  // later overrides win
  return dnd::load_config(dnd::testing::source_path("configs/disk/smoke.yaml"), overrides);
}

void generate(const dnd::Config& c) {
  for (const char* split : {"train", "test"}) {
    const int64_t n =
        std::string(split) == "train" ? c.disk.generator.train_sequences : c.disk.generator.test_sequences;
    dnd::datasets::generate_disk_split(c.disk.generator, c.seed, c.disk.data.dir, split, n, 1, true);
  }
}

double max_weight_diff(const dnd::TensorMap& a, const dnd::TensorMap& b) {
  double d = 0;
  for (const auto& [name, t] : a) d = std::max(d, dnd::testing::max_abs_diff(t, b.at(name)));
  return d;
}

}  // namespace

TEST_CASE("disk filter: online step equals offline run and encodes each frame once", "[disk][filter]") {
  dnd::testing::ScratchDir dir("disk_filter");
  const auto config = smoke_config(dir.path().string());
  generate(config);
  const dnd::datasets::DiskSequenceReader reader(config.disk.data.dir, "test");
  const auto a = reader.load(0), b = reader.load(1);
  const int64_t t0 = dnd::datasets::first_sample_time(config.disk.data);
  const auto frames = torch::stack({a.frames, b.frames}, 1);  // (T, 2, 3, S, S)
  const auto initial = torch::stack(
      {torch::cat({a.position[t0], a.velocity[t0]}), torch::cat({b.position[t0], b.velocity[t0]})});

  dnd::seed_torch(3);
  auto model = dnd::filters::make_disk_model(config);
  dnd::filters::DiskDndFilter online(model, config, dnd::make_cpu_generator(11));
  dnd::filters::DiskDndFilter offline(model, config, dnd::make_cpu_generator(11));

  online.reset(initial);
  std::vector<torch::Tensor> stepped;
  for (int64_t t = 0; t < frames.size(0); ++t) {
    const auto estimate = online.step(frames[t]).mean;
    if (t < t0) {
      CHECK(dnd::testing::max_abs_diff(estimate, initial.slice(1, 0, 2)) == 0.0);  // no estimate before t0
    } else {
      stepped.push_back(estimate);
    }
  }
  CHECK(online.first_time() == t0);
  // One row per time index; rows before first_time() hold the initial position.
  const auto all_rows = offline.run(frames, initial);
  REQUIRE(all_rows.sizes() == torch::IntArrayRef({frames.size(0), 2, 2}));
  CHECK(dnd::testing::max_abs_diff(all_rows.slice(0, 0, t0), initial.slice(1, 0, 2).unsqueeze(0).expand({t0, 2, 2})) == 0.0);
  const auto run = all_rows.slice(0, t0);
  CHECK(dnd::testing::max_abs_diff(torch::stack(stepped, 0), run) <= 1e-5);
  CHECK(online.frames_encoded() == frames.size(0) * 2);  // each frame once, not once per context window
  CHECK(online.heatmaps_encoded() == (frames.size(0) - t0) * 2);
  CHECK(offline.frames_encoded() == online.frames_encoded());
  CHECK(offline.heatmaps_encoded() == online.heatmaps_encoded());
  {
    // The filter's fast path (frame and heatmap in one encoder call, the U-Net snapshot) against the plain
    // composition: each frame encoded alone, then dnd_disk_update with the U-Net module. Both round
    // differently (each U-Net call agrees to ~1e-6, see test_unet_golden), and this untrained model's
    // recursion amplifies that: running the plain composition with 2 threads instead of 1 moves it by
    // ~0.01 px. A wrong update would be off by pixels.
    torch::NoGradGuard no_grad;
    model->eval();
    std::vector<torch::Tensor> tokens;
    for (int64_t t = 0; t < frames.size(0); ++t) {
      tokens.push_back(
          model->vision_encoder->encode_images(dnd::datasets::normalize_images(frames[t], config.disk.data)));
    }
    at::Generator generator = dnd::make_cpu_generator(11);
    auto prior = initial.slice(1, 0, 2);
    std::vector<torch::Tensor> reference;
    for (int64_t t = t0; t < frames.size(0); ++t) {
      std::vector<torch::Tensor> context;
      for (const int64_t i : dnd::datasets::context_indices(config.disk.data, t))
        context.push_back(tokens[i]);
      reference.push_back(dnd::filters::dnd_disk_update(model, config, torch::stack(context, 1), prior,
                                                        dnd::filters::HeatmapKind::kBinary, generator));
      prior = reference.back() + initial.slice(1, 2, 4);
    }
    const double diff = dnd::testing::max_abs_diff(torch::stack(reference, 0), run);
    INFO("fast path against the plain composition: " << diff << " px");
    CHECK(diff <= 0.1);
  }
  {
    // The heatmap encoded on a side thread while the frame is encoded (the test binary runs one intra-op
    // thread, so the side thread is used): the same filter up to the rounding of batch-1 encoder calls,
    // amplified by the untrained recursion as above.
    dnd::filters::DiskDndFilter beside(model, config, dnd::make_cpu_generator(11), /*encode_beside=*/true);
    REQUIRE(beside.encodes_beside());
    const double diff = dnd::testing::max_abs_diff(beside.run(frames, initial).slice(0, t0), run);
    INFO("heatmap encoded beside the frame against one call: " << diff << " px");
    CHECK(diff <= 0.1);
    CHECK(beside.frames_encoded() == offline.frames_encoded());
    CHECK(beside.heatmaps_encoded() == offline.heatmaps_encoded());
    CHECK_FALSE(offline.encodes_beside());
  }
  {
    // The U-Net's calls on a team of two cores, at batch 1 where the team runs: the one-thread estimates to
    // the bit, K team jobs per step (the small CNN encodes on the calling thread alone).
    const auto one = frames.narrow(1, 0, 1), first = initial.narrow(0, 0, 1);
    dnd::filters::DiskDndFilter alone(model, config, dnd::make_cpu_generator(11));
    dnd::filters::DiskDndFilter teamed(model, config, dnd::make_cpu_generator(11));
    const auto team = std::make_shared<dnd::CoreTeam>(2);
    teamed.use_core_team(team);
    CHECK(torch::equal(teamed.run(one, first), alone.run(one, first)));
    CHECK(team->jobs() == config.diffusion.num_steps * (frames.size(0) - t0));
  }
  {
    // Pipelined over the recorded sequence: the frames encoded ahead on the side thread (one, three or the
    // default four per encoder call) while the steps update. The same filter up to the rounding of separate
    // encoder calls, as beside; each frame and heatmap once per run.
    for (const int64_t per_call : {1, 3, 4}) {
      dnd::filters::DiskDndFilter pipelined(model, config, dnd::make_cpu_generator(11));
      const double diff =
          dnd::testing::max_abs_diff(pipelined.run_pipelined(frames, initial, per_call).slice(0, t0), run);
      INFO("pipelined, " << per_call << " frames per call, against one call: " << diff << " px");
      CHECK(diff <= 0.1);
      CHECK(pipelined.frames_encoded() == offline.frames_encoded());
      CHECK(pipelined.heatmaps_encoded() == offline.heatmaps_encoded());
    }
    dnd::filters::DiskDndFilter pipelined(model, config, dnd::make_cpu_generator(11));
    CHECK_THROWS_WITH(pipelined.run_pipelined(frames, initial, 0), Catch::Contains("frames_per_call must be >= 1"));
  }
  {
    // Priors given from outside (the paper's "with gt" ablation): the filter's own priors, the initial
    // position at t0 and x_{t-1} + v after it, reproduce the run; the true positions change the estimates.
    auto own = torch::zeros({frames.size(0), 2, 2});
    own[t0].copy_(initial.slice(1, 0, 2));
    own.slice(0, t0 + 1).copy_(run.slice(0, 0, run.size(0) - 1) + initial.slice(1, 2, 4));
    dnd::filters::DiskDndFilter given(model, config, dnd::make_cpu_generator(11));
    CHECK(dnd::testing::max_abs_diff(given.run_with_priors(frames, initial, own).slice(0, t0), run) <= 1e-6);
    const auto truth = torch::stack({a.position, b.position}, 1);
    dnd::filters::DiskDndFilter told(model, config, dnd::make_cpu_generator(11));
    CHECK(dnd::testing::max_abs_diff(told.run_with_priors(frames, initial, truth).slice(0, t0), run) > 1e-3);
    CHECK_THROWS_WITH(told.run_with_priors(frames, initial, truth.slice(0, 1)),
                      Catch::Contains("priors must be (T, B, 2)"));
  }
  // A different noise stream gives different samples (the comparison above is not vacuous).
  dnd::filters::DiskDndFilter other(model, config, dnd::make_cpu_generator(12));
  CHECK(dnd::testing::max_abs_diff(other.run(frames, initial).slice(0, t0), run) > 1e-3);
}

TEST_CASE("disk update: with disk.condition_on_prior the prior itself enters the condition", "[disk][filter]") {
  // Two priors 0.2 px apart round to the same heatmap pixel, so without the option the update sees the same
  // inputs and (with the same noise) gives the same estimate; with it, the estimates differ. The untrained
  // U-Net's x0 lies outside [-1, 1], so clipping is off here: clipped, both estimates can land on the same
  // bound (CI's BLAS rounded one coordinate across it).
  dnd::testing::ScratchDir dir("disk_condition");
  torch::NoGradGuard no_grad;
  const auto tokens = torch::randn({1, 4, 32});  // the smoke ViNT: 4 context frames, 32-d tokens
  const auto prior = torch::tensor({{10.1f, 12.0f}}), nearby = torch::tensor({{10.3f, 12.0f}});
  for (const bool on : {false, true}) {
    const auto config = smoke_config(dir.path().string(), {fmt::format("disk.condition_on_prior={}", on),
                                                            fmt::format("model.unet.global_cond_dim={}", on ? 34 : 32),
                                                            "diffusion.clip_sample=false"});
    dnd::seed_torch(5);
    auto model = dnd::filters::make_disk_model(config);
    model->eval();
    const auto estimate = [&](const torch::Tensor& p) {
      at::Generator g = dnd::make_cpu_generator(3);
      return dnd::filters::dnd_disk_update(model, config, tokens, p, dnd::filters::HeatmapKind::kBinary, g);
    };
    const double diff = dnd::testing::max_abs_diff(estimate(prior), estimate(nearby));
    INFO("condition_on_prior " << on << ": estimates differ by " << diff << " px");
    if (on) {
      CHECK(diff > 1e-4);
    } else {
      CHECK(diff == 0.0);
    }
  }
}

TEST_CASE("teacher forcing priors: stage 1 is the truth, stage 2 dead-reckons through occlusions; heatmap rows",
          "[disk][train]") {
  dnd::datasets::DiskTrajectory t;
  const int64_t length = 9, t0 = 2;
  t.position =
      torch::stack({torch::arange(length, torch::kFloat32), 10 * torch::arange(length, torch::kFloat32)}, 1);
  t.velocity = torch::ones({length, 2});
  t.occluded = torch::zeros({length}, torch::kBool);
  t.occluded[3] = true;  // occluded at t = 3 and 4
  t.occluded[4] = true;
  {
    // disk.prior_noise_std: the visible rows move by N(0, s^2), the occluded rows stay where they were.
    dnd::datasets::DiskTrajectory long_t;
    const int64_t n = 4000;
    long_t.position = torch::zeros({n, 2});
    long_t.velocity = torch::ones({n, 2});
    long_t.occluded = torch::arange(n) % 4 == 0;  // every 4th frame occluded
    const auto prior = dnd::train::teacher_forcing_positions(long_t, t0, 2);
    at::Generator g = dnd::make_cpu_generator(1);
    CHECK(dnd::testing::max_abs_diff(dnd::train::perturb_visible_priors(long_t, t0, prior, 0.0, g), prior) == 0.0);
    const auto moved = dnd::train::perturb_visible_priors(long_t, t0, prior, 2.0, g) - prior;
    const auto occluded = long_t.occluded.slice(0, t0);
    CHECK(moved.index({occluded}).abs().max().item<double>() == 0.0);
    const auto visible_offsets = moved.index({occluded.logical_not()});
    CHECK(visible_offsets.numel() == 2 * 2999);  // 3998 samples from t0 = 2 on, 999 of them occluded
    CHECK(visible_offsets.std().item<double>() == Approx(2.0).epsilon(0.03));
    CHECK(std::abs(visible_offsets.mean().item<double>()) < 0.08);
    CHECK_THROWS_WITH(dnd::train::perturb_visible_priors(long_t, t0, prior.slice(0, 1), 2.0, g),
                      Catch::Contains("prior must be (3998, 2)"));
  }
  const auto stage1 = dnd::train::teacher_forcing_positions(t, t0, 1);
  CHECK(dnd::testing::max_abs_diff(stage1, t.position.slice(0, t0)) == 0.0);
  // Hand-computed: x_bar_2 = x*_2 = (2, 20); t = 3: visible at 2 -> x*_2 + v = (3, 21); t = 4: occluded at 3
  // -> x_bar_3 + v = (4, 22); t = 5: occluded at 4 -> (5, 23); t = 6: visible at 5 -> x*_5 + v = (6, 51); ...
  const auto expected = torch::tensor(
      {{2.f, 20.f}, {3.f, 21.f}, {4.f, 22.f}, {5.f, 23.f}, {6.f, 51.f}, {7.f, 61.f}, {8.f, 71.f}});
  CHECK(dnd::testing::max_abs_diff(dnd::train::teacher_forcing_positions(t, t0, 2), expected) == 0.0);
  CHECK_THROWS_WITH(dnd::train::teacher_forcing_positions(t, t0, 3), Catch::Contains("stages 1 and 2"));
  // The heatmap fills the last slot of samples t = 3, 4 (rows 1, 2), or of all 7 in stage 2 when always.
  const auto rows = [&](int64_t stage, bool always) {
    const auto r = dnd::train::teacher_forcing_heatmap_rows(t, t0, stage, always);
    return std::vector<int64_t>(r.data_ptr<int64_t>(), r.data_ptr<int64_t>() + r.numel());
  };
  CHECK(rows(1, false) == std::vector<int64_t>{1, 2});
  CHECK(rows(2, false) == std::vector<int64_t>{1, 2});
  CHECK(rows(1, true) == std::vector<int64_t>{1, 2});
  CHECK(rows(2, true) == std::vector<int64_t>{0, 1, 2, 3, 4, 5, 6});
  // The evaluation's occlusion reference: the truth where visible, x_{t-1} + v through t = 3, 4.
  const auto reference = torch::tensor(
      {{2.f, 20.f}, {3.f, 21.f}, {4.f, 22.f}, {5.f, 50.f}, {6.f, 60.f}, {7.f, 70.f}, {8.f, 80.f}});
  CHECK(dnd::testing::max_abs_diff(dnd::eval::occlusion_reference(t, t0), reference) == 0.0);
}

TEST_CASE("disk training: stage 1 lowers the loss, a stopped run resumes bit for bit, stage 3 runs",
          "[disk][train]") {
  dnd::testing::ScratchDir dir("disk_train");
  const auto base = smoke_config(dir.path().string());
  generate(base);
  const auto config =
      smoke_config(dir.path().string(), {"train.steps=80", "train.log_every=20", "optim.lr=3e-3"});
  dnd::train::DiskTask task(config);
  const auto outcome = dnd::train::run_training(config, task, 0, true);
  REQUIRE(outcome.finished);
  std::ifstream metrics(dir.file("run/metrics.csv"));
  std::string header, first, line, last;
  std::getline(metrics, header);
  std::getline(metrics, first);
  while (std::getline(metrics, line)) last = line;
  const double first_loss = std::stod(first.substr(first.find(',') + 1));
  const double last_loss = std::stod(last.substr(last.find(',') + 1));
  INFO("loss of the first 20 steps " << first_loss << ", of the last 20 " << last_loss);
  CHECK(last_loss < 0.75 * first_loss);  // seed 0: about 0.95 -> 0.53
  CHECK(header == "step,loss,lr,grad_norm,samples_per_s");  // DnD has no monitored values

  SECTION("the Backprop KF's metrics rows report its learned Q, which moves") {
    auto kf = smoke_config(dir.path().string(),
                           {"disk.method=backprop_kf", "disk.use_prediction=false", "model.vint.context_size=3",
                            "disk.baseline.sensor_head=true", "train.stage=3", "train.steps=4", "train.log_every=2",
                            "optim.lr=1e-2", "train.run_dir=" + dir.file("kf")});
    dnd::train::DiskTask task_kf(kf);
    const auto start = task_kf.monitored_values();
    REQUIRE(start.size() == 5);
    CHECK(start[0].first == "q_std_x");
    CHECK(start[0].second == Approx(kf.disk.baseline.kf_process_std).epsilon(1e-6));
    REQUIRE(dnd::train::run_training(kf, task_kf, 0, true).finished);
    const auto end = task_kf.monitored_values();
    std::ifstream rows(dir.file("kf/metrics.csv"));
    std::string kf_header, row, kf_last;
    std::getline(rows, kf_header);
    while (std::getline(rows, row)) kf_last = row;
    CHECK(kf_header == "step,loss,lr,grad_norm,samples_per_s,q_std_x,q_std_y,q_std_vx,q_std_vy,r_weight_max");
    std::stringstream values(kf_last);
    std::vector<double> numbers;
    for (std::string v; std::getline(values, v, ',');) numbers.push_back(std::stod(v));
    REQUIRE(numbers.size() == 10);
    for (size_t i = 0; i < end.size(); ++i) {
      INFO(end[i].first);
      CHECK(numbers[5 + i] == Approx(end[i].second).epsilon(1e-5));
    }
    CHECK(std::abs(end[0].second - start[0].second) > 1e-3);  // 4 Adam steps at 1e-2 move log Q by about 0.04
  }

  SECTION("resume") {
    // The resumed run also evaluates every 2 steps; that must not change its training.
    const std::vector<std::string> o{"train.steps=6", "train.log_every=2"};
    auto straight = o, resumed = o;
    straight.push_back("train.run_dir=" + dir.file("straight"));
    resumed.insert(resumed.end(), {"train.run_dir=" + dir.file("resumed"), "train.eval_every=2", "train.eval_max=3"});
    const auto c1 = smoke_config(dir.path().string(), straight),
               c2 = smoke_config(dir.path().string(), resumed);
    const auto periodic = dnd::eval::disk_periodic_evaluation(c2);
    REQUIRE(periodic);
    CHECK(dnd::eval::disk_watch_split(c2) == "test");  // no val split in the smoke preset
    auto with_val = c2;
    with_val.disk.generator.validation_sequences = 2;
    CHECK(dnd::eval::disk_watch_split(with_val) == "val");
    dnd::train::DiskTask t1(c1);
    dnd::train::run_training(c1, t1, 0, true);
    {
      dnd::train::DiskTask first_half(c2);
      CHECK_FALSE(dnd::train::run_training(c2, first_half, 3, true, periodic).finished);
    }
    dnd::train::DiskTask second_half(c2);
    CHECK(dnd::train::run_training(c2, second_half, 0, true, periodic).finished);
    const auto a = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("straight")));
    const auto b = dnd::load_checkpoint(dnd::train::latest_checkpoint_path(dir.file("resumed")));
    CHECK(max_weight_diff(a.model, b.model) == 0.0);
    CHECK(max_weight_diff(a.ema, b.ema) == 0.0);

    // Rows at steps 2, 4, 6; the last is the evaluation of the final EMA weights on 3 test trajectories.
    std::ifstream progress(dir.file("resumed/eval_progress.csv"));
    std::vector<std::string> rows;
    for (std::string line; std::getline(progress, line);) rows.push_back(line);
    REQUIRE(rows.size() == 4);
    CHECK(rows[0] == "step,rmse_px,rmse_visible_px,rmse_occluded_px");
    CHECK(rows[1].rfind("2,", 0) == 0);
    CHECK(rows[2].rfind("4,", 0) == 0);
    REQUIRE(rows[3].rfind("6,", 0) == 0);
    const auto final_eval =
        dnd::eval::evaluate_disk_checkpoint(dnd::train::latest_checkpoint_path(dir.file("resumed")), false, "test", 3,
                                            dir.file("final_eval"));
    CHECK(std::stod(rows[3].substr(2)) == Approx(final_eval.summary.front().rmse_mean).epsilon(1e-5));
    // frames.csv holds every estimate: the per-trajectory RMSE recomputed from its rows is the reported one.
    const int64_t per_trajectory = c1.disk.generator.frames - dnd::datasets::first_sample_time(c1.disk.data);
    const auto evaluated = static_cast<int64_t>(final_eval.trajectories.size());  // the smoke test split has 2
    REQUIRE(final_eval.frames.size() == static_cast<size_t>(evaluated * per_trajectory));
    for (const auto& trajectory : final_eval.trajectories) {
      double sq = 0;
      int64_t count = 0;
      for (const auto& f : final_eval.frames) {
        if (f.trajectory != trajectory.index) continue;
        CHECK(f.time == dnd::datasets::first_sample_time(c1.disk.data) + count);
        sq += std::pow(f.estimate_x - f.truth_x, 2) + std::pow(f.estimate_y - f.truth_y, 2);
        ++count;
      }
      CHECK(count == per_trajectory);
      CHECK(std::sqrt(sq / (2.0 * count)) == Approx(trajectory.rmse).epsilon(1e-4));
    }
    std::ifstream frames_csv(dir.file("final_eval/frames.csv"));
    int64_t lines = 0;
    for (std::string line; std::getline(frames_csv, line);) ++lines;
    CHECK(lines == 1 + evaluated * per_trajectory);
  }

  SECTION("stage 3 (BPTT) starts from the stage-1 checkpoint and its gradients reach the sensor") {
    auto c3 = smoke_config(dir.path().string(),
                           {"train.stage=3", "train.steps=2", "train.run_dir=" + dir.file("bptt"),
                            "train.init_from=" + outcome.checkpoint_path});
    dnd::train::DiskTask t3(c3);
    at::Generator g = dnd::make_cpu_generator(0);
    t3.start_at(0);
    t3.model().train();
    t3.loss(g, {}).backward();
    double vint_grad = 0;
    for (const auto& p : t3.model().named_parameters()) {
      if (p.key().rfind("vision_encoder.obs_encoder", 0) == 0 && p.value().grad().defined()) {
        vint_grad += p.value().grad().abs().sum().item<double>();
      }
    }
    CHECK(vint_grad > 0);
    CHECK(dnd::train::run_training(c3, t3, 0, true).finished);
    // With train.bptt_trains_encoder=false no gradient reaches the per-image encoder, but the transformer's do.
    auto fixed = c3;
    fixed.train.bptt_trains_encoder = false;
    dnd::train::DiskTask t4(fixed);
    t4.start_at(0);
    t4.model().train();
    t4.loss(g, {}).backward();
    double encoder_grad = 0, transformer_grad = 0;
    for (const auto& p : t4.model().named_parameters()) {
      const auto& grad = p.value().grad();
      if (!grad.defined()) continue;
      const double size = grad.abs().sum().item<double>();
      if (p.key().rfind("vision_encoder.obs_encoder", 0) == 0) encoder_grad += size;
      if (p.key().rfind("vision_encoder.compress_obs_enc", 0) == 0) encoder_grad += size;
      if (p.key().rfind("vision_encoder.sa_encoder", 0) == 0) transformer_grad += size;
    }
    CHECK(encoder_grad == 0.0);
    CHECK(transformer_grad > 0);
  }
}
