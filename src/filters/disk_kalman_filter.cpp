#include "src/filters/disk_kalman_filter.h"

#include <torch/torch.h>

#include "datasets/disk_dataset.h"
#include "src/core/check.h"
#include "src/filters/process_models.h"

namespace dnd::filters {
namespace {

torch::Tensor observation_matrix() { return torch::eye(2, 4); }

// A fitted covariance of the checkpoint: `side` x `side`, finite, floating point.
torch::Tensor fitted_entry(const TensorMap& fitted, const std::string& key, int64_t side) {
  const auto it = fitted.find(key);
  DND_CHECK(it != fitted.end(), "piecewise_kf: the checkpoint has no fitted '", key,
            "' (it is written when its stage-1 run finishes)");
  const auto& t = it->second;
  DND_CHECK(t.is_floating_point() && t.dim() == 2 && t.size(0) == side && t.size(1) == side &&
                torch::isfinite(t).all().item<bool>(),
            "piecewise_kf: the checkpoint's fitted '", key, "' is ", t.dtype(), " of shape ", t.sizes(),
            ", not a finite ", side, "x", side, " matrix; train the stage-1 run again");
  return t.to(torch::kFloat32);
}

}  // namespace

torch::Tensor innovation_distance(const Gaussian& prior, const torch::Tensor& z, const torch::Tensor& r, double jitter) {
  const auto y = (z - prior.mean.slice(1, 0, 2)).unsqueeze(2);  // (B, 2, 1)
  const auto s = prior.covariance.slice(1, 0, 2).slice(2, 0, 2) + r + jitter * torch::eye(2, z.options());
  return torch::matmul(y.transpose(1, 2), torch::linalg::solve(s, y, /*left=*/true)).view(-1);
}

DiskKalmanRecursion::DiskKalmanRecursion(models::DiskModel model, const Config& config, const TensorMap& fitted)
    : model_(std::move(model)), config_(config) {
  DND_CHECK(model_->output_layer, "DiskKalmanRecursion needs a model with a sensor head (disk.method backprop_kf "
            "or piecewise_kf), not one of disk.method ", config.disk.method);
  if (!learned_noise()) {
    measurement_covariance_ = fitted_entry(fitted, "measurement_covariance", 2);
    process_covariance_ = fitted_entry(fitted, "process_covariance", 4);
  }
}

void DiskKalmanRecursion::reset(const torch::Tensor& initial) {
  DND_CHECK(initial.dim() == 2 && initial.size(1) == 4, "Kalman filter: initial state must be (B, 4), got ",
            initial.sizes());
  const auto& b = config_.disk.baseline;
  const double s = b.kf_initial_std, sv = b.kf_initial_velocity_std < 0 ? s : b.kf_initial_velocity_std;
  belief_.mean = initial.to(torch::kFloat32);
  belief_.covariance =
      torch::diag(torch::tensor({s * s, s * s, sv * sv, sv * sv}, belief_.mean.options())).expand({initial.size(0), 4, 4});
  started_ = false;
}

Gaussian DiskKalmanRecursion::advance(const torch::Tensor& feature) {
  const auto out = model_->output_layer->forward(feature);
  const auto z = out.slice(1, 0, 2) * config_.disk.data.position_scale;
  const bool learned = learned_noise();
  const auto device = feature.device();
  if (started_) {
    const auto q = learned ? torch::diag(model_->process_noise_log_std.mul(2).exp()) : process_covariance_.to(device);
    belief_ = kalman_predict(belief_, ConstantVelocity::transition_matrix().to(device), q);
  }
  started_ = true;
  const auto r = !learned ? measurement_covariance_.to(device)
                 : model_->noise_head ? cholesky_covariance(model_->noise_head->forward(feature))
                                      : cholesky_covariance(out.slice(1, 2, 5));
  const double jitter = config_.disk.baseline.kf_jitter;
  auto posterior = kalman_update(belief_, z, r, observation_matrix().to(device), jitter).posterior;
  if (const double gate = config_.disk.baseline.kf_gate; gate > 0) {
    const auto keep = innovation_distance(belief_, z, r, jitter) <= gate;  // (B,)
    posterior.mean = torch::where(keep.unsqueeze(1), posterior.mean, belief_.mean);
    posterior.covariance = torch::where(keep.view({-1, 1, 1}), posterior.covariance, belief_.covariance);
  }
  belief_ = posterior;
  return belief_;
}

TensorMap fit_piecewise_noise(models::DiskModel& model, const Config& config) {
  DND_CHECK(config.disk.generator.validation_sequences > 0,
            "piecewise_kf estimates R on the val split: set disk.generator.validation_sequences > 0 and run dnd "
            "generate-disks --split val");
  torch::NoGradGuard no_grad;
  model->eval();
  const auto device = model->parameters().front().device();
  const auto& data = config.disk.data;
  const int64_t first = datasets::first_sample_time(data);
  const datasets::DiskSequenceReader val(data.dir, "val"), train(data.dir, "train");
  val.check_generated_by(config.disk.generator);
  torch::Tensor error_moment = torch::zeros({2, 2}, torch::kFloat64);
  int64_t errors = 0;
  for (int64_t i = 0; i < val.size(); ++i) {
    const auto t = val.load(i);
    const auto z = model->output_layer->forward(context_features(model, config, t.frames.to(device))).slice(1, 0, 2) *
                   data.position_scale;
    auto e = (z.cpu() - t.position.slice(0, first)).to(torch::kFloat64);
    if (config.disk.baseline.pkf_fit_visible_only) {
      e = e.index_select(0, t.occluded.slice(0, first).to(torch::kBool).logical_not().nonzero().view(-1));
    }
    error_moment += torch::matmul(e.t(), e);
    errors += e.size(0);
  }
  torch::Tensor residual_moment = torch::zeros({2, 2}, torch::kFloat64);
  int64_t residuals = 0;
  for (int64_t i = 0; i < train.size(); ++i) {
    const auto t = train.load(i);
    const auto r = (t.position.slice(0, 1) - t.position.slice(0, 0, -1) - t.velocity.slice(0, 0, -1))
                       .to(torch::kFloat64);
    residual_moment += torch::matmul(r.t(), r);
    residuals += r.size(0);
  }
  DND_CHECK(errors > 1 && residuals > 1, "piecewise_kf: too few frames to estimate R and Q");
  auto q = torch::eye(4, torch::kFloat64) * 1e-6;
  q.slice(0, 0, 2).slice(1, 0, 2).copy_(residual_moment / static_cast<double>(residuals));
  return {{"measurement_covariance", (error_moment / static_cast<double>(errors)).to(torch::kFloat32)},
          {"process_covariance", q.to(torch::kFloat32)}};
}

DiskKalmanFilter::DiskKalmanFilter(models::DiskModel model, Config config, const TensorMap& fitted)
    : DiskFeatureFilter(model, std::move(config)), recursion_(model, config_, fitted) {}

void DiskKalmanFilter::start(const torch::Tensor& initial_state) { recursion_.reset(initial_state); }

Belief DiskKalmanFilter::update(const torch::Tensor& feature) {
  const auto posterior = recursion_.advance(feature);
  return {posterior.mean, posterior.covariance};
}

}  // namespace dnd::filters
