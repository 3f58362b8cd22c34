#include "eval/kitti_probe.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <filesystem>

#include "datasets/kitti_dataset.h"
#include "eval/kitti_eval.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/constants.h"

namespace dnd::eval {
namespace {

// Features (N, F) of every sample of `trajectories` and the truth's (v, omega) (N, 2) in m/s and rad/s.
std::pair<torch::Tensor, torch::Tensor> features_and_velocities(models::KittiModel& model,
                                                                const std::vector<datasets::KittiTrajectory>& trajectories) {
  torch::NoGradGuard no_grad;
  constexpr int64_t kChunk = 256;
  std::vector<torch::Tensor> features, velocities;
  const torch::Device device = model->state_std.device();
  for (const auto& t : trajectories) {
    for (int64_t begin = 0; begin < t.length(); begin += kChunk) {
      const int64_t end = std::min(t.length(), begin + kChunk);
      features.push_back(model->encode(t.observations(begin, end).to(device)).to(torch::kCPU, torch::kFloat64));
      velocities.push_back(t.state.slice(0, begin, end).slice(1, 3, 5).to(torch::kFloat64));
    }
  }
  return {torch::cat(features), torch::cat(velocities)};
}

// RMSE per column of (N, 2) predictions against the truth, omega converted to degrees.
std::pair<double, double> rmse(const torch::Tensor& predicted, const torch::Tensor& truth) {
  const auto r = (predicted - truth).pow(2).mean(0).sqrt();
  return {r[0].item<double>(), r[1].item<double>() * kDegreesPerRadian};
}

}  // namespace

KittiProbeResult kitti_linear_probe(const std::string& checkpoint, const std::string& split, bool use_raw,
                                    const std::vector<std::string>& overrides, const std::string& out_dir,
                                    double ridge) {
  DND_CHECK(split == "test" || split == "val", "--linear-probe: the split is test or val, not ", split);
  DND_CHECK(ridge > 0, "kitti_linear_probe: the ridge penalty must be > 0");
  Config config;
  auto model = load_kitti_model(checkpoint, use_raw, &config, overrides);
  model->eval();
  const auto fold = datasets::kitti_fold(config.kitti.data.folds, config.kitti.data.fold,
                                         config.kitti.data.val_sequences);
  const auto sequences = split == "test" ? std::vector<std::string>{fold.test} : fold.val;
  DND_CHECK(!sequences.empty(), "kitti: fold ", fold.index, " has no validation sequence (kitti.data.val_sequences = 0)");
  const datasets::KittiReader reader(config.kitti.data);
  const auto [train_x, train_y] = features_and_velocities(model, reader.load_all(fold.train));
  const auto [eval_x, eval_y] = features_and_velocities(model, reader.load_all(sequences));

  // Standardised features and a bias column; (X^T X + ridge n I') w = X^T y, the bias unpenalised.
  const auto mean = train_x.mean(0), std = train_x.std(0, false).clamp_min(1e-12);
  const auto design = [&](const torch::Tensor& x) {
    return torch::cat({(x - mean) / std, torch::ones({x.size(0), 1}, x.options())}, 1);
  };
  const auto x = design(train_x);
  const int64_t n = x.size(0), f = x.size(1);
  auto penalty = torch::eye(f, x.options()) * (ridge * static_cast<double>(n));
  penalty[f - 1][f - 1] = 0.0;
  const auto weights = at::linalg_solve(x.t().mm(x) + penalty, x.t().mm(train_y));

  KittiProbeResult r;
  r.checkpoint = checkpoint;
  r.split = split;
  r.fold = fold.index;
  r.train_samples = n;
  r.eval_samples = eval_x.size(0);
  r.feature_dim = train_x.size(1);
  r.ridge = ridge;
  std::tie(r.probe_v, r.probe_omega) = rmse(design(eval_x).mm(weights), eval_y);
  {
    torch::NoGradGuard no_grad;
    const auto head = model->denormalize_velocities(model->sensor->velocities(eval_x.to(torch::kFloat32)));
    std::tie(r.head_v, r.head_omega) = rmse(head.to(torch::kFloat64), eval_y);
  }
  std::tie(r.mean_v, r.mean_omega) = rmse(train_y.mean(0, true).expand_as(eval_y), eval_y);
  if (!out_dir.empty()) {
    std::filesystem::create_directories(out_dir);
    const nlohmann::json json{{"checkpoint", r.checkpoint}, {"split", r.split}, {"fold", r.fold},
                              {"train_samples", r.train_samples}, {"eval_samples", r.eval_samples},
                              {"feature_dim", r.feature_dim}, {"ridge", r.ridge},
                              {"rmse_v_m_per_s", {{"probe", r.probe_v}, {"head", r.head_v}, {"mean", r.mean_v}}},
                              {"rmse_omega_deg_per_s",
                               {{"probe", r.probe_omega}, {"head", r.head_omega}, {"mean", r.mean_omega}}}};
    write_text_atomically((std::filesystem::path(out_dir) / "linear_probe.json").string(), json.dump(2) + "\n");
  }
  return r;
}

std::string kitti_probe_markdown(const KittiProbeResult& r) {
  return fmt::format(
      "Linear probe of {} on fold {}'s {} sequence ({} features; fitted on {} training samples, scored on {}; "
      "ridge {}):\n\n| (v, ω) from | v RMSE (m/s) | ω RMSE (deg/s) |\n|---|---|---|\n"
      "| a ridge regression on the CNN's features | {:.4f} | {:.4f} |\n"
      "| the CNN's velocity head | {:.4f} | {:.4f} |\n| the training mean | {:.4f} | {:.4f} |\n",
      r.checkpoint, r.fold, r.split, r.feature_dim, r.train_samples, r.eval_samples, r.ridge, r.probe_v,
      r.probe_omega, r.head_v, r.head_omega, r.mean_v, r.mean_omega);
}

}  // namespace dnd::eval
