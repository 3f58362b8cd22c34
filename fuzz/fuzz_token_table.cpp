// The heatmap token table reader: a stored table is used only where it fits the model and config.
#include <torch/torch.h>

#include <cstddef>
#include <cstdint>

#include "fuzz/fuzz_support.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/filters/disk_methods.h"
#include "src/filters/heatmap_token_table.h"

namespace {
dnd::Config config;
dnd::models::DiskModel model{nullptr};
std::string input_path;
}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  at::set_num_threads(1);
  const std::string dir = dnd::fuzz::scratch_dir("token_table");
  config = dnd::parse_config("{}", "fuzz", {"task=disk", "disk.generator.image_size=12", "model.vint.encoder=small-cnn",
                                            "model.vint.small_cnn_channels=[4,4,4]", "model.vint.encoding_size=8",
                                            "model.vint.attention_heads=2", "model.unet.global_cond_dim=8",
                                            "disk.generator.position_margin=3", "disk.generator.radius_min=2",
                                            "disk.generator.radius_max=3", "disk.generator.occlusion_pixels=2"});
  model = dnd::filters::make_disk_model(config);
  input_path = dir + "/input.heatmap_tokens";
  dnd::filters::HeatmapTokenTable::load_or_build(model, config, dir + "/seed.heatmap_tokens");
  dnd::fuzz::offer_seed(dir + "/seed.heatmap_tokens", "table");
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  dnd::fuzz::write_file(input_path, data, size);
  return dnd::fuzz::guarded([&] {
    std::string problem;
    dnd::filters::HeatmapTokenTable::read_stored(model, config, input_path, &problem);
  });
}
