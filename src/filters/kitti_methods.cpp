#include "src/filters/kitti_methods.h"

#include <torch/torch.h>

#include "src/core/check.h"
#include "src/core/rng.h"
#include "src/filters/dead_reckoning.h"
#include "src/filters/kitti_dnd_filter.h"
#include "src/filters/kitti_gaussian_filters.h"
#include "src/filters/kitti_lstm_filters.h"
#include "src/filters/kitti_particle_filter.h"
#include "src/filters/kitti_smoother.h"
#include "src/filters/method_list.h"
#include "src/filters/process_models.h"

namespace dnd::filters {
namespace {

template <GaussianFilterKind kind>
std::unique_ptr<Filter> gaussian(models::KittiModel model, const Config& config, uint64_t seed) {
  return std::make_unique<KittiGaussianFilter>(std::move(model), config, kind, make_cpu_generator(seed));
}
template <bool dynamics>
std::unique_ptr<Filter> lstm(models::KittiModel model, const Config& config, uint64_t seed) {
  return std::make_unique<KittiLstmFilter>(std::move(model), config, dynamics, make_cpu_generator(seed));
}
std::unique_ptr<Filter> dnd(models::KittiModel model, const Config& config, uint64_t seed) {
  return std::make_unique<KittiDndFilter>(std::move(model), config, KittiVelocitySource::kDiffusion,
                                          make_cpu_generator(seed));
}
std::unique_ptr<Filter> particle(models::KittiModel model, const Config& config, uint64_t seed) {
  return std::make_unique<KittiParticleFilter>(std::move(model), config, make_cpu_generator(seed));
}
std::unique_ptr<Filter> smoother(models::KittiModel model, const Config& config, uint64_t seed) {
  return std::make_unique<KittiSmoother>(std::move(model), config, make_cpu_generator(seed));
}

using L = KittiLoss;
using models::KittiLstm;
// The parts (models/kitti_model.h, kitti_baselines.h): the diffusion update, or a baseline's noise models,
// state-dependent Q, process residual, likelihood, LSTM.
constexpr models::KittiParts kDiffusionUpdate{true, {}};
constexpr models::KittiParts kGaussianParts{false, {true, true, true, false, KittiLstm::kNone}};
constexpr models::KittiParts kParticleParts{false, {true, true, true, true, KittiLstm::kNone}};
constexpr models::KittiParts kLstmDynamicsParts{false, {false, true, false, false, KittiLstm::kDynamics}};
constexpr models::KittiParts kLstmParts{false, {false, true, false, false, KittiLstm::kUnidirectional}};
constexpr models::KittiParts kSmootherParts{false, {true, false, false, false, KittiLstm::kNone}};

// method, label, parts, loss of stages 0, 1, 2, 3, whether stage 3 trains the sensor, filter

const std::vector<KittiMethodSpec> kMethods = {
    {KittiMethod::kDnd,
     "DnD",
     kDiffusionUpdate,
     {L::kSensor, L::kDiffusion, L::kDiffusion, L::kDndBptt},
     SensorInStage3::kAsConfigured,
     dnd},
    {KittiMethod::kDekf,
     "dEKF",
     kGaussianParts,
     {L::kSensor, L::kNone, L::kNone, L::kFilterRollout},
     SensorInStage3::kTrains,
     gaussian<GaussianFilterKind::kExtended>},
    {KittiMethod::kDukf,
     "dUKF",
     kGaussianParts,
     {L::kSensor, L::kNone, L::kNone, L::kFilterRollout},
     SensorInStage3::kTrains,
     gaussian<GaussianFilterKind::kUnscented>},
    {KittiMethod::kDmcukf,
     "dMCUKF",
     kGaussianParts,
     {L::kSensor, L::kNone, L::kNone, L::kFilterRollout},
     SensorInStage3::kTrains,
     gaussian<GaussianFilterKind::kMonteCarlo>},
    {KittiMethod::kDpf,
     "dPF-M-lrn",
     kParticleParts,
     {L::kSensor, L::kNone, L::kNone, L::kMixtureRollout},
     SensorInStage3::kTrains,
     particle},
    {KittiMethod::kLstmDy,
     "LSTM (dy.)",
     kLstmDynamicsParts,
     {L::kSensor, L::kNone, L::kNone, L::kFilterRollout},
     SensorInStage3::kTrains,
     lstm<true>},
    {KittiMethod::kLstmUni,
     "LSTM (uni.)",
     kLstmParts,
     {L::kSensor, L::kNone, L::kNone, L::kPoseRollout},
     SensorInStage3::kTrains,
     lstm<false>},
    {KittiMethod::kSmoother,
     "E2E Loss",
     kSmootherParts,
     {L::kSensor, L::kNone, L::kNone, L::kSmootherSolve},
     SensorInStage3::kFrozen,
     smoother},
};

// The reference filters: the sensor alone (from any checkpoint) and the process model alone (none).
struct ReferenceSpec {
  const char* name;
  bool needs_model;
  std::unique_ptr<Filter> (*make)(models::KittiModel model, const Config& config, uint64_t seed);
};

const std::vector<ReferenceSpec> kReferences = {
    {"sensor", true,
     [](models::KittiModel model, const Config& config, uint64_t seed) -> std::unique_ptr<Filter> {
       return std::make_unique<KittiDndFilter>(std::move(model), config, KittiVelocitySource::kSensorHead,
                                               make_cpu_generator(seed));
     }},
    {"dead_reckoning", false,
     [](models::KittiModel, const Config& config, uint64_t) -> std::unique_ptr<Filter> {
       return std::make_unique<DeadReckoning>(std::make_shared<Unicycle>(config.kitti.data.dt), 0, false);
     }},
};

const ReferenceSpec* find_reference(const std::string& name) {
  return find_named(kReferences, name);
}

}  // namespace

const std::vector<KittiMethodSpec>& kitti_methods() {
  return kMethods;
}

const KittiMethodSpec& kitti_method(KittiMethod method) {
  return find_method(kMethods, method, "kitti.method");
}

KittiLoss kitti_stage_loss(const Config& config) {
  return stage_loss(kitti_method(config.kitti.method).stage_loss, 0, config.train.stage, KittiLoss::kNone,
                    "kitti.method", config.kitti.method);
}

models::KittiModel make_kitti_model(const Config& config) {
  return models::KittiModel(config, kitti_method(config.kitti.method).parts);
}

std::string kitti_method_label(const Config& config) {
  const auto& spec = kitti_method(config.kitti.method);
  if (spec.stage_loss[3] != KittiLoss::kSmootherSolve) return spec.label;
  return str_cat(spec.label, config.kitti.baseline.smoother_loss == SmootherLoss::kVel ? ", Vel" : ", Pos");
}

std::vector<std::string> kitti_filter_names() {
  return filter_names(kMethods, kReferences);
}

bool kitti_filter_is_reference(const std::string& name) {
  return find_reference(name) != nullptr;
}

void check_kitti_filter(const std::string& name, const Config& config) {
  if (find_reference(name)) return;
  const auto method = choice_from_name<KittiMethod>(name);
  if (!method) {
    std::string list;
    for (const auto& n : kitti_filter_names()) list += (list.empty() ? "" : ", ") + n;
    throw Error("no filter '" + name + "' for task kitti (there are: " + list + ")");
  }
  DND_CHECK(*method == config.kitti.method, "filter '", name,
            "': the checkpoint holds a model of kitti.method ", config.kitti.method);
}

std::unique_ptr<Filter> make_kitti_filter(const std::string& name, models::KittiModel model,
                                          const Config& config, uint64_t noise_seed) {
  check_kitti_filter(name, config);
  if (const auto* reference = find_reference(name)) {
    DND_CHECK(!reference->needs_model || model, "filter '", name, "' needs a model with its weights");
    return reference->make(std::move(model), config, noise_seed);
  }
  DND_CHECK(model, "filter '", name, "' needs a model with its weights");
  return make_kitti_filter(std::move(model), config, noise_seed);
}

std::unique_ptr<Filter> make_kitti_filter(models::KittiModel model, const Config& config,
                                          uint64_t noise_seed) {
  return kitti_method(config.kitti.method).make_filter(std::move(model), config, noise_seed);
}

std::unique_ptr<Filter> make_kitti_filter(const std::string& name, const Config& config,
                                          const Checkpoint* checkpoint, bool use_raw, uint64_t noise_seed) {
  const auto* reference = find_reference(name);
  if (reference && !reference->needs_model) return reference->make(nullptr, config, noise_seed);
  DND_CHECK(checkpoint != nullptr, "filter '", name, "' needs a checkpoint with its weights");
  auto model = make_kitti_model(config);
  model->to(torch::Device(config.runtime.device));
  load_checkpoint_weights(*model, *checkpoint, use_raw, "checkpoint");
  return make_kitti_filter(name, model, config, noise_seed);
}

}  // namespace dnd::filters
