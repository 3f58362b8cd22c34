#include "src/filters/registry.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <algorithm>

#include "datasets/disk_dataset.h"
#include "models/disk_model.h"
#include "models/kitti_model.h"
#include "src/core/check.h"
#include "src/core/rng.h"
#include "src/filters/dead_reckoning.h"
#include "src/filters/dnd_disk_filter.h"
#include "src/filters/dnd_kitti_filter.h"
#include "src/filters/kitti_gaussian_filters.h"
#include "src/filters/kitti_lstm_filters.h"
#include "src/filters/kitti_particle_filter.h"
#include "src/filters/kitti_smoother.h"
#include "src/filters/kalman_disk_filter.h"
#include "src/filters/process_models.h"
#include "src/filters/sequence_disk_filter.h"

namespace dnd::filters {
namespace {

template <class Model>
Model load_model(const Config& config, const Checkpoint& checkpoint, bool use_raw) {
  Model model(config);
  model->to(torch::Device(config.runtime.device));
  load_checkpoint_weights(*model, checkpoint, use_raw, "checkpoint");
  return model;
}

}  // namespace

std::vector<std::string> filter_names(const std::string& task) {
  if (task == "disk") return {"dnd", "vint", "backprop_kf", "piecewise_kf", "lstm", "transformer", "dead_reckoning"};
  if (task == "kitti")
    return {"dnd", "sensor", "dekf", "dukf", "dmcukf", "dpf", "lstm_dy", "lstm_uni", "smoother", "dead_reckoning"};
  return {};
}

std::unique_ptr<Filter> make_filter(const std::string& name, const Config& config, const Checkpoint* checkpoint,
                                    bool use_raw, uint64_t noise_seed) {
  const auto names = filter_names(config.task);
  if (std::find(names.begin(), names.end(), name) == names.end()) {
    std::string list;
    for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
    throw Error("no filter '" + name + "' for task " + config.task + " (there are: " + list + ")");
  }
  if (name == "dead_reckoning") {
    if (config.task == "disk")
      return std::make_unique<DeadReckoning>(std::make_shared<ConstantVelocity>(),
                                             datasets::first_sample_time(config.disk.data), true);
    return std::make_unique<DeadReckoning>(std::make_shared<Unicycle>(config.kitti.data.dt), 0, false);
  }
  DND_CHECK(checkpoint != nullptr, "filter '", name, "' needs a checkpoint with its weights");
  if (config.task == "kitti") {
    DND_CHECK(name == "sensor" || config.kitti.method == name, "filter '", name,
              "': the checkpoint holds a model of kitti.method ", config.kitti.method);
    return make_kitti_filter(name, load_model<models::KittiModel>(config, *checkpoint, use_raw), config, noise_seed);
  }
  DND_CHECK(config.disk.method == name, "filter '", name, "': the checkpoint holds a model of disk.method ",
            config.disk.method);
  return make_disk_filter(load_model<models::DiskModel>(config, *checkpoint, use_raw), config, checkpoint->extra,
                          noise_seed);
}

std::unique_ptr<Filter> make_disk_filter(models::DiskModel model, const Config& config, const TensorMap& fitted,
                                         uint64_t noise_seed) {
  const auto& name = config.disk.method;
  if (name == "dnd" || name == "vint")
    return std::make_unique<DiskDndFilter>(model, config, make_cpu_generator(noise_seed));
  if (name == "backprop_kf" || name == "piecewise_kf") return std::make_unique<DiskKalmanFilter>(model, config, fitted);
  return std::make_unique<DiskSequenceFilter>(model, config);
}

std::unique_ptr<Filter> make_kitti_filter(const std::string& name, models::KittiModel model, const Config& config,
                                          uint64_t noise_seed) {
  auto generator = make_cpu_generator(noise_seed);
  if (name == "dnd" || name == "sensor")
    return std::make_unique<KittiFilter>(
        model, config, name == "dnd" ? KittiVelocitySource::kDiffusion : KittiVelocitySource::kSensorHead, generator);
  if (name == "dekf") return std::make_unique<KittiGaussianFilter>(model, config, GaussianFilterKind::kExtended, generator);
  if (name == "dukf") return std::make_unique<KittiGaussianFilter>(model, config, GaussianFilterKind::kUnscented, generator);
  if (name == "dmcukf")
    return std::make_unique<KittiGaussianFilter>(model, config, GaussianFilterKind::kMonteCarlo, generator);
  if (name == "dpf") return std::make_unique<KittiParticleFilter>(model, config, generator);
  if (name == "lstm_dy" || name == "lstm_uni")
    return std::make_unique<KittiLstmFilter>(model, config, name == "lstm_dy", generator);
  if (name == "smoother") return std::make_unique<KittiSmoother>(model, config, generator);
  throw Error("no KITTI filter '" + name + "'");
}

std::string kitti_method_label(const Config& config) {
  const auto& m = config.kitti.method;
  if (m == "dekf") return "dEKF";
  if (m == "dukf") return "dUKF";
  if (m == "dmcukf") return "dMCUKF";
  if (m == "dpf") return "dPF-M-lrn";
  if (m == "lstm_dy") return "LSTM (dy.)";
  if (m == "lstm_uni") return "LSTM (uni.)";
  if (m == "smoother") return config.kitti.baseline.smoother_loss == "vel" ? "E2E loss, Vel" : "E2E loss, Pos";
  return "DnD";
}

std::string disk_method_label(const Config& config) {
  const auto& d = config.disk;
  const std::string stage = fmt::format("after stage {}", config.train.stage);
  if (d.method == "dnd")
    return fmt::format("DnD (K = {}, {}{}{})", config.diffusion.num_steps, stage, d.use_prediction ? "" : ", no pred",
                       d.eval_prior_from_truth ? ", prior = the truth" : "");
  if (d.method == "vint") return fmt::format("VinT ({}{})", stage, d.use_prediction ? "" : ", w.o. pred");
  if (d.method == "backprop_kf") return fmt::format("Backprop KF ({})", stage);
  if (d.method == "piecewise_kf") return "Piecewise KF";
  if (d.method == "lstm") return d.baseline.residual ? "LSTM (residual on constant velocity)" : "LSTM";
  return d.baseline.residual ? "Transformer (residual on constant velocity)" : "Transformer";
}

}  // namespace dnd::filters
