// .pt files: the archive and pickle checks (src/core/torch_archive.h), LibTorch's unpickler behind them and
// the checkpoint's field checks, as `dnd import` reads a file from outside.
#include <torch/torch.h>

#include <cstddef>
#include <cstdint>

#include "fuzz/fuzz_support.h"
#include "models/diffusion_update.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"

namespace {
std::string input_path;
}

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  at::set_num_threads(1);
  const std::string dir = dnd::fuzz::scratch_dir("checkpoint");
  input_path = dir + "/input.pt";
  // Seeds: a checkpoint of a small update step and a plain dict of tensors, as the project writes them.
  const auto config = dnd::parse_config("{}", "fuzz seed", {"model.unet.down_dims=[4,8]", "model.unet.step_embed_dim=4",
                                                            "model.unet.global_cond_dim=2", "model.unet.input_dim=2",
                                                            "model.unet.n_groups=2"});
  dnd::models::DiffusionUpdate update(config.model.unet, config.diffusion);
  dnd::Checkpoint c;
  c.config_yaml = dnd::to_yaml(config);
  c.step = 3;
  c.model = c.ema = dnd::state_dict(*update);
  c.rng["train"] = at::detail::getDefaultCPUGenerator().get_state();
  dnd::save_checkpoint(c, dir + "/seed_checkpoint.pt");
  dnd::save_tensor_file({{"w", torch::arange(6, torch::kFloat32).view({2, 3})}, {"n", torch::tensor(int64_t{4})}},
                        dir + "/seed_tensors.pt");
  // Each also without the checksum (as torch.save writes files), so that mutations reach the pickle checks
  // and LibTorch's unpickler instead of stopping at the checksum.
  for (const std::string name : {"checkpoint", "tensors"}) {
    const std::string path = dir + "/seed_" + name + ".pt";
    dnd::fuzz::offer_seed(path, name + ".pt");
    std::string bytes = dnd::fuzz::read_file(path);
    bytes.resize(bytes.size() - 28);  // "dnd-fnv1a64:" and 16 hex digits
    bytes[bytes.size() - 2] = bytes[bytes.size() - 1] = 0;
    dnd::fuzz::write_file(path, bytes.data(), bytes.size());
    dnd::fuzz::offer_seed(path, name + "_without_checksum.pt");
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  dnd::fuzz::write_file(input_path, data, size);
  return dnd::fuzz::guarded([&] { dnd::load_foreign_file(input_path); });
}
