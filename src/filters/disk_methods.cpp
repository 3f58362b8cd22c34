#include "src/filters/disk_methods.h"

#include <torch/torch.h>

#include "datasets/disk_dataset.h"
#include "src/core/check.h"
#include "src/core/rng.h"
#include "src/filters/dead_reckoning.h"
#include "src/filters/disk_dnd_filter.h"
#include "src/filters/disk_kalman_filter.h"
#include "src/filters/disk_sensor_filter.h"
#include "src/filters/disk_sequence_filter.h"
#include "src/filters/method_list.h"
#include "src/filters/process_models.h"

namespace dnd::filters {
namespace {

std::unique_ptr<Filter> dnd_filter(models::DiskModel model, const Config& config, const TensorMap&,
                                   uint64_t seed) {
  return std::make_unique<DiskDndFilter>(std::move(model), config, make_cpu_generator(seed));
}
std::unique_ptr<Filter> kalman_filter(models::DiskModel model, const Config& config, const TensorMap& fitted,
                                      uint64_t) {
  return std::make_unique<DiskKalmanFilter>(std::move(model), config, fitted);
}
std::unique_ptr<Filter> sequence_filter(models::DiskModel model, const Config& config, const TensorMap&,
                                        uint64_t) {
  return std::make_unique<DiskSequenceFilter>(std::move(model), config);
}

constexpr DiskLoss kNone = DiskLoss::kNone, kDiffusion = DiskLoss::kDiffusion,
                   kHeadRmse = DiskLoss::kHeadRmse, kRollout = DiskLoss::kRollout;

// The parts (models/disk_model.h): diffusion update, head outputs, learned Q, LSTM, transformer.
constexpr models::DiskParts kDiffusionUpdate{true, 0, false, false, false};
constexpr models::DiskParts kPositionHead{false, 2, false, false, false};
constexpr models::DiskParts kKalmanHead{false, 5, true, false, false};  // z_t, R_t's Cholesky factor; Q
constexpr models::DiskParts kLstmParts{false, 2, false, true, false};
constexpr models::DiskParts kTransformerParts{false, 2, false, false, true};
constexpr bool kPredictionOptional = true;

// method, label, parts, loss of stages 1, 2, 3, what is fitted after training, whether the prediction
// heatmap is optional, filter
const std::vector<DiskMethodSpec> kMethods = {
    {DiskMethod::kDnd,
     "DnD",
     kDiffusionUpdate,
     {kDiffusion, kDiffusion, kRollout},
     nullptr,
     kPredictionOptional,
     dnd_filter},
    {DiskMethod::kVint,
     "VinT",
     kPositionHead,
     {kHeadRmse, kHeadRmse, kRollout},
     nullptr,
     kPredictionOptional,
     dnd_filter},
    {DiskMethod::kBackpropKf,
     "Backprop KF",
     kKalmanHead,
     {kHeadRmse, kNone, kRollout},
     nullptr,
     !kPredictionOptional,
     kalman_filter},
    {DiskMethod::kPiecewiseKf,
     "Piecewise KF",
     kPositionHead,
     {kHeadRmse, kNone, kNone},
     fit_piecewise_noise,
     !kPredictionOptional,
     kalman_filter},
    {DiskMethod::kLstm,
     "LSTM",
     kLstmParts,
     {kNone, kNone, kRollout},
     nullptr,
     !kPredictionOptional,
     sequence_filter},
    {DiskMethod::kTransformer,
     "Transformer",
     kTransformerParts,
     {kNone, kNone, kRollout},
     nullptr,
     !kPredictionOptional,
     sequence_filter},
};

// The reference filters, built from a checkpoint of another method or from none.
struct ReferenceSpec {
  const char* name;
  const char* label;
  bool needs_checkpoint;
  std::unique_ptr<Filter> (*make)(models::DiskModel model, const Config& config);
};

const std::vector<ReferenceSpec> kReferences = {
    {"sensor", "Sensor alone", true,
     [](models::DiskModel model, const Config& config) -> std::unique_ptr<Filter> {
       return std::make_unique<DiskSensorFilter>(std::move(model), config);
     }},
    {"dead_reckoning", "Process model (dead reckoning)", false,
     [](models::DiskModel, const Config& config) -> std::unique_ptr<Filter> {
       return std::make_unique<DeadReckoning>(std::make_shared<ConstantVelocity>(),
                                              datasets::first_sample_time(config.disk.data), true);
     }},
};

const ReferenceSpec* find_reference(const std::string& name) {
  return find_named(kReferences, name);
}

}  // namespace

const std::vector<DiskMethodSpec>& disk_methods() {
  return kMethods;
}

const DiskMethodSpec& disk_method(DiskMethod method) {
  return find_method(kMethods, method, "disk.method");
}

DiskLoss disk_stage_loss(const Config& config) {
  return stage_loss(disk_method(config.disk.method).stage_loss, 1, config.train.stage, DiskLoss::kNone,
                    "disk.method", config.disk.method);
}

models::DiskModel make_disk_model(const Config& config) {
  return models::DiskModel(config, disk_method(config.disk.method).parts);
}

std::string disk_method_label(const Config& config) {
  const auto& spec = disk_method(config.disk.method);
  std::vector<std::string> details;
  if (spec.parts.diffusion_update) details.push_back(str_cat("K = ", config.diffusion.num_steps));
  if (!spec.fit_after_training) details.push_back(str_cat("after stage ", config.train.stage));
  if (spec.prediction_optional && !config.disk.use_prediction) details.push_back("w.o. pred");
  if (config.disk.eval_prior_from_truth) details.push_back("prior = the truth");
  if ((spec.parts.lstm || spec.parts.transformer) && config.disk.baseline.sensor_head)
    details.push_back("correcting its sensor");
  else if ((spec.parts.lstm || spec.parts.transformer) && config.disk.baseline.residual)
    details.push_back("residual on constant velocity");
  std::string out = spec.label;
  for (size_t i = 0; i < details.size(); ++i) out += (i == 0 ? " (" : ", ") + details[i];
  return details.empty() ? out : out + ")";
}

std::vector<std::string> disk_filter_names() {
  return filter_names(kMethods, kReferences);
}

bool disk_filter_is_reference(const std::string& name) {
  return find_reference(name) != nullptr;
}

std::string disk_filter_label(const std::string& name) {
  if (const auto* reference = find_reference(name)) return reference->label;
  const auto method = choice_from_name<DiskMethod>(name);
  DND_CHECK(method, "no disk filter '", name, "'");
  return disk_method(*method).label;
}

void check_disk_filter(const std::string& name, const Config& config) {
  const auto* reference = find_reference(name);
  const auto method = choice_from_name<DiskMethod>(name);
  if (!reference && !method) {
    std::string list;
    for (const auto& n : disk_filter_names()) list += (list.empty() ? "" : ", ") + n;
    throw Error("no filter '" + name + "' for task disk (there are: " + list + ")");
  }
  DND_CHECK(reference || *method == config.disk.method, "filter '", name,
            "': the checkpoint holds a model of disk.method ", config.disk.method);
  if (reference && reference->needs_checkpoint) {
    DND_CHECK(disk_method(config.disk.method).parts.head_outputs > 0 && !config.disk.use_prediction, "filter '",
              name, "' reads the linear head of a model that sees the frames only, which disk.method ",
              config.disk.method, config.disk.use_prediction ? " with disk.use_prediction true" : "",
              " has not (use a VinT (w.o. pred), Piecewise KF or Backprop KF run)");
  }
}

std::unique_ptr<Filter> make_disk_filter(const std::string& name, const Config& config,
                                         const Checkpoint* checkpoint, bool use_raw, uint64_t noise_seed) {
  check_disk_filter(name, config);
  const auto* reference = find_reference(name);
  if (reference && !reference->needs_checkpoint) return reference->make(nullptr, config);
  DND_CHECK(checkpoint != nullptr, "filter '", name, "' needs a checkpoint with its weights");
  auto model = make_disk_model(config);
  model->to(torch::Device(config.runtime.device));
  load_checkpoint_weights(*model, *checkpoint, use_raw, "checkpoint");
  if (reference) return reference->make(model, config);
  return make_disk_filter(model, config, checkpoint->extra, noise_seed);
}

std::unique_ptr<Filter> make_disk_watch_filter(models::DiskModel model, const Config& config,
                                               uint64_t noise_seed) {
  if (disk_method(config.disk.method).fit_after_training)
    return find_reference("sensor")->make(model, config);
  return make_disk_filter(std::move(model), config, {}, noise_seed);
}

std::unique_ptr<Filter> make_disk_filter(models::DiskModel model, const Config& config,
                                         const TensorMap& fitted, uint64_t noise_seed) {
  return disk_method(config.disk.method).make_filter(std::move(model), config, fitted, noise_seed);
}

}  // namespace dnd::filters
