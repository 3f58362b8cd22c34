#include "src/filters/heatmap_token_table.h"

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <torch/torch.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "datasets/disk_dataset.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/fnv.h"
#include "src/filters/disk_sensor.h"

namespace dnd::filters {
namespace {

int64_t grid_offset(const Config& config) { return static_cast<int64_t>(std::floor(config.disk.data.heatmap_radius)); }
int64_t grid_side(const Config& config) { return config.disk.generator.image_size + 2 * grid_offset(config); }

// The tokens (n, E) of table rows `index` (n) (layout in the header), with `model` in eval mode, no gradients.
torch::Tensor encode_rows(models::DiskModel& model, const Config& config, const torch::Tensor& index) {
  const int64_t offset = grid_offset(config), side = grid_side(config), count = side * side + 1;
  const float far = -static_cast<float>(10 * (side + config.disk.data.heatmap_radius));
  auto centres = torch::stack({index.remainder(side) - offset, index.div(side, "floor") - offset}, 1)
                     .to(torch::kFloat32);
  // The last row: a centre far outside the image, whose heatmap is empty.
  centres.masked_fill_((index == count - 1).unsqueeze(1), far);
  const auto device = model->parameters().front().device();
  const auto heat = prior_heatmap(config, centres.to(device), HeatmapKind::kBinary);
  return model->vision_encoder->encode_images(datasets::normalize_images(heat, config.disk.data));
}

// Why a stored table cannot be used ("" if it can): its layout, shape and values must be those the model and
// config give, checked on a few rows encoded again (a table of zeros, shifted rows or NaN is rebuilt).
std::string stored_table_problem(const TensorMap& file, models::DiskModel& model, const Config& config,
                                 uint64_t wanted_key) {
  const auto k = file.find("key"), t = file.find("tokens"), l = file.find("layout");
  if (k == file.end() || t == file.end() || l == file.end()) return "it lacks key, tokens or layout";
  if (k->second.numel() != 1 || k->second.scalar_type() != torch::kInt64 ||
      static_cast<uint64_t>(k->second.item<int64_t>()) != wanted_key)
    return "it was built for other encoder weights or heatmap settings";
  const int64_t side = grid_side(config);
  if (l->second.numel() != 2 || l->second.scalar_type() != torch::kInt64 || l->second[0].item<int64_t>() != grid_offset(config) ||
      l->second[1].item<int64_t>() != side)
    return "its layout is not the one of this config's image size and heatmap radius";
  const auto& tokens = t->second;
  const auto probe = torch::tensor({int64_t{0}, side * (side / 2) + side / 2, side * side});  // corner, centre, empty
  const auto expected = encode_rows(model, config, probe).to(torch::kCPU);
  if (tokens.dim() != 2 || tokens.size(0) != side * side + 1 || tokens.size(1) != expected.size(1) ||
      tokens.scalar_type() != expected.scalar_type())
    return fmt::format("its tokens are {} of shape {}, not {} of shape ({}, {})", c10::toString(tokens.scalar_type()),
                       tokens.sizes(), c10::toString(expected.scalar_type()), side * side + 1, expected.size(1));
  if (!torch::isfinite(tokens).all().item<bool>()) return "its tokens hold NaN or infinite values";
  const double scale = 1.0 + expected.abs().max().item<double>();
  const double error = (tokens.index_select(0, probe) - expected).abs().max().item<double>();
  if (error > 1e-4 * scale) return fmt::format("its tokens differ from the encoder's by {:.3g}", error);
  return "";
}

}  // namespace

uint64_t HeatmapTokenTable::key(models::DiskModel& model, const Config& config) {
  uint64_t hash = kFnvOffsetBasis;
  for (const auto& [name, tensor] : state_dict(*model->vision_encoder)) {
    if (name.rfind("obs_encoder.", 0) != 0 && name.rfind("compress_obs_enc.", 0) != 0) continue;
    hash = fnv1a64(name.data(), name.size(), hash);
    const auto t = tensor.detach().to(torch::kCPU).contiguous();
    hash = fnv1a64(t.data_ptr(), t.numel() * t.element_size(), hash);
  }
  const auto& d = config.disk.data;
  const std::string settings = fmt::format("{} {:.17g} {} {}", config.disk.generator.image_size, d.heatmap_radius,
                                           fmt::join(d.image_mean, ","), fmt::join(d.image_std, ","));
  return fnv1a64(settings.data(), settings.size(), hash);
}

HeatmapTokenTable HeatmapTokenTable::build(models::DiskModel& model, const Config& config, int64_t batch) {
  DND_CHECK(batch >= 1, "HeatmapTokenTable::build: batch must be >= 1");
  const auto t0 = std::chrono::steady_clock::now();
  HeatmapTokenTable table;
  table.offset_ = grid_offset(config);
  table.side_ = grid_side(config);
  table.key_ = key(model, config);
  model->eval();
  torch::NoGradGuard no_grad;
  const int64_t count = table.side_ * table.side_ + 1;
  std::vector<torch::Tensor> tokens;
  for (int64_t start = 0; start < count; start += batch) {
    tokens.push_back(encode_rows(model, config, torch::arange(start, std::min(start + batch, count), torch::kInt64)));
  }
  table.tokens_ = torch::cat(tokens, 0);
  table.build_seconds_ = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return table;
}

std::string HeatmapTokenTable::path_beside(const std::string& checkpoint) { return checkpoint + ".heatmap_tokens"; }

std::optional<HeatmapTokenTable> HeatmapTokenTable::read_stored(models::DiskModel& model, const Config& config,
                                                                const std::string& path, std::string* problem) {
  std::string why;
  try {
    const auto file = load_tensor_file(path, Checksum::kRequired);
    model->eval();
    torch::NoGradGuard no_grad;
    const uint64_t wanted = key(model, config);
    why = stored_table_problem(file, model, config, wanted);
    if (why.empty()) {
      HeatmapTokenTable table;
      table.offset_ = grid_offset(config);
      table.side_ = grid_side(config);
      table.key_ = wanted;
      table.tokens_ = file.at("tokens").to(model->parameters().front().device());
      return table;
    }
  } catch (const Error& e) {
    why = e.what();
  }
  if (problem) *problem = why;
  return std::nullopt;
}

HeatmapTokenTable HeatmapTokenTable::load_or_build(models::DiskModel& model, const Config& config,
                                                   const std::string& path, bool* rebuilt) {
  if (std::filesystem::is_regular_file(path)) {
    std::string problem;
    if (auto stored = read_stored(model, config, path, &problem)) {
      if (rebuilt) *rebuilt = false;
      return std::move(*stored);
    }
    std::fprintf(stderr, "heatmap token table %s cannot be used (%s); rebuilding it\n", path.c_str(), problem.c_str());
  }
  auto table = build(model, config);
  if (rebuilt) *rebuilt = true;
  try {
    save_tensor_file({{"key", torch::tensor(static_cast<int64_t>(table.key_))},
                      {"layout", torch::tensor({table.offset_, table.side_})},
                      {"tokens", table.tokens_.to(torch::kCPU)}},
                     path);
  } catch (const Error& e) {
    std::fprintf(stderr, "warning: the heatmap token table could not be written to %s: %s\n", path.c_str(), e.what());
  }
  return table;
}

torch::Tensor HeatmapTokenTable::lookup(const torch::Tensor& priors) const {
  DND_CHECK(tokens_.defined(), "HeatmapTokenTable::lookup on an empty table");
  DND_CHECK(priors.dim() == 2 && priors.size(1) == 2, "HeatmapTokenTable::lookup: priors must be (B, 2), got ",
            priors.sizes());
  // The binary heatmap rounds the centre (models/heatmap_fusion.h); the same rounding here.
  const auto grid = priors.detach().to(torch::kFloat32).round().to(torch::kCPU) + static_cast<float>(offset_);
  const auto inside = (grid >= 0).all(1) & (grid < static_cast<float>(side_)).all(1);
  const auto cell = (grid.select(1, 1) * static_cast<float>(side_) + grid.select(1, 0)).to(torch::kInt64);
  const auto row = torch::where(inside, cell, torch::full_like(cell, side_ * side_));
  return tokens_.index_select(0, row.to(tokens_.device())).to(priors.device());
}

}  // namespace dnd::filters
