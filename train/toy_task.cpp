#include "train/toy_task.h"

#include <torch/torch.h>

#include "datasets/toy_conditional.h"
#include "src/core/check.h"
#include "src/core/rng.h"

namespace dnd::train {

std::vector<ConditionalMoments> sample_moments(models::DiffusionUpdate& update, const Config& config,
                                               at::Generator& generator) {
  torch::NoGradGuard no_grad;
  const auto device = update->parameters().front().device();
  std::vector<ConditionalMoments> out;
  for (const double c : config.toy.eval_conditions) {
    const auto cond = torch::full({config.toy.eval_samples, 1}, c, torch::TensorOptions().device(device));
    const auto x =
        update->sample(cond, generator).select(1, 0).select(1, 0).to(torch::kCPU).to(torch::kFloat64);
    out.push_back({c, x.mean().item<double>(), x.std().item<double>(), datasets::toy_mean(config.toy, c),
                   datasets::toy_std(config.toy), datasets::toy_mode_fraction(config.toy, c, x)});
  }
  return out;
}

ToyTask::ToyTask(const Config& config) : config_(config), device_(config.runtime.device) {
  if (config.model.unet.input_dim != 1) {
    throw ConfigError("model.unet.input_dim", "task toy diffuses a scalar: set it to 1");
  }
  if (config.model.unet.global_cond_dim != 1) {
    throw ConfigError("model.unet.global_cond_dim", "task toy has a scalar condition: set it to 1");
  }
  seed_torch(config.seed);
  update_ = models::DiffusionUpdate(config.model.unet, config.diffusion);
  update_->to(device_);
}

torch::Tensor ToyTask::loss(at::Generator& generator, const BatchShard& shard) {
  const auto batch = datasets::draw_toy_batch(config_.toy, shard.global(config_.train.batch_size), generator);
  const auto x = shard.mine(batch.x), cond = shard.mine(batch.cond);
  const auto x0 = x.to(device_).unsqueeze(1).expand({-1, config_.diffusion.horizon, 1}).contiguous();
  return update_->loss(x0, cond.to(device_), generator, shard);
}

std::vector<MetricRow> toy_moment_rows(torch::nn::Module& model, const Config& config, at::Generator& generator) {
  auto* impl = dynamic_cast<models::DiffusionUpdateImpl*>(&model);
  DND_CHECK(impl != nullptr, "toy_moment_rows needs a DiffusionUpdate");
  models::DiffusionUpdate update(std::shared_ptr<models::DiffusionUpdateImpl>(impl, [](auto*) {}));
  std::vector<MetricRow> rows;
  for (const auto& m : sample_moments(update, config, generator)) {
    rows.push_back({{"cond", m.cond},
                    {"mean", m.mean},
                    {"true_mean", m.true_mean},
                    {"std", m.std},
                    {"true_std", m.true_std},
                    {"mode_fraction", m.mode_fraction}});
  }
  return rows;
}

std::shared_ptr<torch::nn::Module> ToyTask::make_model_copy() const {
  auto copy = models::DiffusionUpdate(config_.model.unet, config_.diffusion);
  copy->to(device_);
  return copy.ptr();
}

}  // namespace dnd::train
