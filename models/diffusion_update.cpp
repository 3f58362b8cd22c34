#include "models/diffusion_update.h"

#include "src/core/check.h"

namespace dnd::models {

DiffusionUpdateImpl::DiffusionUpdateImpl(const UnetConfig& unet_config,
                                         const DiffusionConfig& diffusion_config)
    : scheduler_(diffusion_config),
      horizon_(diffusion_config.horizon),
      estimate_samples_(diffusion_config.estimate_samples),
      loss_noise_draws_(diffusion_config.loss_noise_draws) {
  unet = register_module("noise_pred_net", ConditionalUnet1D(unet_config));
}

torch::Tensor DiffusionUpdateImpl::loss(const torch::Tensor& x0, const torch::Tensor& cond,
                                        at::Generator& generator, const BatchShard& shard) {
  DND_CHECK(x0.dim() == 3 && x0.size(1) == horizon_ && x0.size(2) == state_dim(),
            "DiffusionUpdate::loss: x0 must be (B, ", horizon_, ", ", state_dim(), "), got ", x0.sizes());
  DND_CHECK(cond.dim() == 2 && cond.size(0) == x0.size(0), "DiffusionUpdate::loss: cond must be (", x0.size(0),
            ", C), got ", cond.sizes());
  // Each sample repeated loss_noise_draws times, each copy with its own diffusion step and noise.
  const bool repeat = loss_noise_draws_ > 1;
  const auto x = repeat ? x0.repeat_interleave(loss_noise_draws_, 0) : x0;
  const auto c = repeat ? cond.repeat_interleave(loss_noise_draws_, 0) : cond;
  const int64_t batch = x.size(0);
  const auto cpu = torch::TensorOptions().dtype(torch::kFloat32);
  const auto noise =
      shard.mine(torch::randn({shard.global(batch), x.size(1), x.size(2)}, generator, cpu)).to(x.device());
  const auto steps =
      shard.mine(torch::randint(scheduler_.num_steps(), {shard.global(batch)}, generator, cpu.dtype(torch::kInt64)))
          .to(x.device());
  const auto noisy = scheduler_.add_noise(x, noise, steps);
  // The U-Net as a differentiable snapshot: at a horizon of a few rows its convolutions are small dense
  // products, several times faster forward and backward than LibTorch's CPU convolutions at these sizes.
  const auto snapshot = inference(/*differentiable=*/true);
  return torch::mse_loss(snapshot.forward(noisy, 0, snapshot.condition(c, steps)), noise);
}

torch::Tensor DiffusionUpdateImpl::sample(const torch::Tensor& cond, at::Generator& generator) {
  DND_CHECK(cond.dim() == 2, "DiffusionUpdate::sample: cond must be (B, C), got ", cond.sizes());
  const int64_t batch = cond.size(0);
  const auto steps = cond.options().dtype(torch::kInt64);
  return reverse_diffusion(batch, cond.device(), generator, [&](const torch::Tensor& x, int64_t k) {
    return unet->forward(x, torch::full({batch}, k, steps), cond);
  });
}

torch::Tensor DiffusionUpdateImpl::sample(const UnetInference& frozen, const torch::Tensor& cond,
                                          at::Generator& generator) {
  DND_CHECK(cond.dim() == 2, "DiffusionUpdate::sample: cond must be (B, C), got ", cond.sizes());
  DND_CHECK(frozen.horizon() == horizon_ && frozen.num_steps() == scheduler_.num_steps(),
            "DiffusionUpdate::sample: the U-Net snapshot is for horizon ", frozen.horizon(),
            " and K = ", frozen.num_steps(), ", this update has ", horizon_, " and ", scheduler_.num_steps());
  const auto film = frozen.condition(cond);
  return reverse_diffusion(cond.size(0), cond.device(), generator,
                           [&](const torch::Tensor& x, int64_t k) { return frozen.forward(x, k, film); });
}

torch::Tensor DiffusionUpdateImpl::estimate(const UnetInference& frozen, const torch::Tensor& cond,
                                            at::Generator& generator) {
  if (estimate_samples_ == 1) return sample(frozen, cond, generator);
  // Row s * B + b of the repeated batch is sample s of condition b.
  const auto samples = sample(frozen, cond.repeat({estimate_samples_, 1}), generator);
  return samples.view({estimate_samples_, cond.size(0), horizon_, state_dim()}).mean(0);
}

UnetInference DiffusionUpdateImpl::inference(bool differentiable) {
  return UnetInference(*unet, horizon_, scheduler_.num_steps(), differentiable);
}

torch::Tensor DiffusionUpdateImpl::reverse_diffusion(
    int64_t batch, const torch::Device& device, at::Generator& generator,
    const std::function<torch::Tensor(const torch::Tensor&, int64_t)>& eps) {
  const auto cpu = torch::TensorOptions().dtype(torch::kFloat32);
  const std::vector<int64_t> shape{batch, horizon_, state_dim()};
  auto x = torch::randn(shape, generator, cpu).to(device);
  for (int64_t k = scheduler_.num_steps() - 1; k >= 0; --k) {
    const auto predicted = eps(x, k);
    const auto noise =
        k > 0 && scheduler_.adds_noise() ? torch::randn(shape, generator, cpu).to(device) : torch::Tensor();
    x = scheduler_.step(predicted, k, x, noise);
  }
  return x;
}

}  // namespace dnd::models
