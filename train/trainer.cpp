#include "train/trainer.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <signal.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "src/core/check.h"
#include "src/core/distributed.h"
#include "src/core/ema.h"
#include "src/core/fused_updates.h"
#include "src/core/lr_schedule.h"
#include "src/core/progress.h"
#include "src/core/rng.h"
#include "src/core/run_lock.h"

namespace dnd::train {
namespace {

namespace fs = std::filesystem;

// AdamW over the model's parameters: group 0 those that no optim.lr_scales entry names, then one group per
// entry (the first entry whose prefix a parameter's name starts with).
torch::optim::AdamW make_optimizer(const OptimConfig& o, torch::nn::Module& model) {
  const auto scales = o.parsed_lr_scales();
  std::vector<std::vector<torch::Tensor>> groups(scales.size() + 1);
  for (const auto& p : model.named_parameters()) {
    size_t g = 0;
    for (size_t i = 0; i < scales.size() && g == 0; ++i)
      if (p.key().rfind(scales[i].prefix, 0) == 0) g = i + 1;
    groups[g].push_back(p.value());
  }
  for (size_t i = 0; i < scales.size(); ++i) {
    DND_CHECK(!groups[i + 1].empty(), "optim.lr_scales: no parameter's name starts with '", scales[i].prefix,
              "' (the model's state-dict names, e.g. vision_encoder.*)");
  }
  const auto options = torch::optim::AdamWOptions(o.lr).betas({o.beta1, o.beta2}).eps(o.eps).weight_decay(o.weight_decay);
  std::vector<torch::optim::OptimizerParamGroup> param_groups;
  for (auto& g : groups) {
    param_groups.emplace_back(std::move(g), std::make_unique<torch::optim::AdamWOptions>(options));
  }
  return torch::optim::AdamW(std::move(param_groups), options);
}

// The schedule's rate `lr` at optimiser step `step` for every group, times its optim.lr_scales entry's scale.
void set_lr(torch::optim::Optimizer& optimizer, const std::vector<LrScale>& scales, double lr, int64_t step) {
  auto& groups = optimizer.param_groups();
  for (size_t g = 0; g < groups.size(); ++g) {
    double scale = 1;
    if (g > 0) {
      const auto& s = scales[g - 1];
      if (s.until == 0 || step < s.until) scale = s.scale;
    }
    groups[g].options().set_lr(lr * scale);
  }
}

double global_grad_norm(torch::nn::Module& model) {
  std::vector<torch::Tensor> norms;
  for (const auto& p : model.parameters()) {
    if (p.grad().defined()) norms.push_back(p.grad().detach().norm().to(torch::kFloat64));
  }
  return norms.empty() ? 0.0 : torch::stack(norms).norm().item<double>();
}

// The whole model strictly, or only the children named in `modules` (each must be complete in `weights`).
void load_initial_weights(torch::nn::Module& model, const TensorMap& weights, const std::vector<std::string>& modules,
                          const std::string& source) {
  if (modules.empty()) return load_state_dict(model, weights, source);
  torch::NoGradGuard no_grad;
  for (const auto& prefix : modules) {
    int64_t copied = 0;
    for (auto& [name, tensor] : state_dict(model)) {
      if (name.rfind(prefix + ".", 0) != 0) continue;
      const auto it = weights.find(name);
      DND_CHECK(it != weights.end(), source, " has no '", name, "' (train.init_from_modules: ", prefix, ")");
      DND_CHECK(it->second.sizes() == tensor.sizes(), source, ": '", name, "' is ", it->second.sizes(), ", the model's ",
                tensor.sizes());
      tensor.copy_(it->second);
      ++copied;
    }
    DND_CHECK(copied > 0, "train.init_from_modules: the model has no child '", prefix, "'");
  }
}

// A process killed while writing a file of the run folder (a checkpoint, config.yaml, metrics, a report or
// a plot) leaves its temporary NAME.tmp.PID behind (src/core/atomic_file.h). With the folder locked, those of
// processes that are gone are removed; a live writer's (a `dnd eval` beside the run) is left alone.
void remove_abandoned_temporaries(const fs::path& run_dir, bool quiet) {
  std::error_code listing;
  std::vector<fs::path> abandoned;
  for (auto it = fs::recursive_directory_iterator(run_dir, fs::directory_options::skip_permission_denied, listing);
       it != fs::recursive_directory_iterator(); it.increment(listing)) {
    if (listing) break;
    const std::string name = it->path().filename().string();
    const size_t at = name.rfind(".tmp.");
    if (at == std::string::npos || at + 5 >= name.size()) continue;
    const std::string pid = name.substr(at + 5);
    if (pid.size() > 9 || !std::all_of(pid.begin(), pid.end(), [](char c) { return c >= '0' && c <= '9'; })) continue;
    if (::kill(static_cast<pid_t>(std::stol(pid)), 0) == 0 || errno != ESRCH) continue;  // its writer lives
    abandoned.push_back(it->path());
  }
  for (const auto& path : abandoned) {
    std::error_code ignored;
    fs::remove(path, ignored);
    if (!quiet) std::fprintf(stderr, "removed %s, left by an interrupted write\n", path.c_str());
  }
}

}  // namespace

std::string latest_checkpoint_path(const std::string& run_dir) {
  return (fs::path(run_dir) / "checkpoints" / "latest.pt").string();
}

TrainOutcome run_training(const Config& config, TrainingTask& task, int64_t max_steps_this_call, bool quiet,
                          const PeriodicEvaluation& periodic, const FinalEvaluation& final_evaluation) {
  const fs::path run_dir(config.train.run_dir);
  const DistributedEnvironment environment = distributed_environment();
  std::unique_ptr<DataParallelGroup> group;
  if (environment.data_parallel()) {
    DND_CHECK(task.trains_data_parallel(), "task ", config.task, " does not train data-parallel (WORLD_SIZE=",
              environment.world_size, "); train it in one process");
    group = std::make_unique<DataParallelGroup>(
        environment, std::chrono::milliseconds(static_cast<int64_t>(config.runtime.distributed_timeout_s * 1000)));
  }
  const bool writer = environment.rank == 0;  // rank 0 alone writes the run folder
  if (!writer) quiet = true;
  std::unique_ptr<RunLock> lock;  // held until this call returns
  const std::string config_yaml = to_yaml(config);
  if (writer) {
    fs::create_directories(run_dir);
    lock = std::make_unique<RunLock>(run_dir.string());
    remove_abandoned_temporaries(run_dir, quiet);
    write_text_atomically((run_dir / "config.yaml").string(), config_yaml);
  }
  if (group) group->barrier();  // the folder is ready before any rank reads its checkpoint

  torch::nn::Module& model = task.model();
  auto optimizer = make_optimizer(config.optim, model);
  const auto lr_scales = config.optim.parsed_lr_scales();
  Ema ema(config.ema, model);
  at::Generator generator = make_cpu_generator(derive_seed(config.seed, "train"));
  int64_t step = 0;
  TensorMap fitted;  // TrainingTask::fit_after_training, kept in every later checkpoint

  const std::string ckpt_path = latest_checkpoint_path(run_dir.string());
  if (fs::exists(ckpt_path)) {
    const Checkpoint c = load_checkpoint(ckpt_path);
    if (c.config_yaml != config_yaml) {  // shown with --quiet too: the run continues under other settings
      std::fprintf(stderr, "note: %s was written with a different config; resuming with the current one\n",
                   ckpt_path.c_str());
    }
    load_state_dict(model, c.model, ckpt_path + " [model]");
    ema.restore(c.ema, c.step, ckpt_path + " [ema]");
    load_adamw_state(optimizer, model, c.optimizer, ckpt_path + " [optimizer]");
    at::Generator torch_default = at::detail::getDefaultCPUGenerator();  // a handle to the global generator
    for (auto [name, target] : {std::pair<const char*, at::Generator*>{"train", &generator},
                                {"torch_default", &torch_default}}) {
      const auto it = c.rng.find(name);
      DND_CHECK(it != c.rng.end(), ckpt_path, " lacks the generator state '", name, "'");
      const auto expected = target->get_state();
      DND_CHECK(it->second.scalar_type() == expected.scalar_type() && it->second.sizes() == expected.sizes(), ckpt_path,
                ": generator state '", name, "' is ", it->second.dtype(), " of shape ", it->second.sizes(),
                "; this LibTorch's CPU generator state is ", expected.dtype(), " of shape ", expected.sizes());
      target->set_state(it->second.contiguous());
    }
    step = c.step;
    fitted = c.extra;
    if (!quiet)
      std::fprintf(stderr, "resuming %s at step %lld\n", ckpt_path.c_str(), static_cast<long long>(step));
  }

  auto save = [&]() {
    if (!writer) return;
    Checkpoint c;
    c.config_yaml = config_yaml;
    c.step = step;
    c.model = state_dict(model);
    c.ema = ema.weights();
    c.optimizer = adamw_state(optimizer, model);
    c.rng["train"] = generator.get_state();
    c.rng["torch_default"] = at::detail::getDefaultCPUGenerator().get_state();
    c.extra = fitted;
    save_checkpoint(c, ckpt_path);
  };

  if (step == 0 && !config.train.init_from.empty()) {
    // A stage starts from the previous stage's raw weights (reference: load_run); optimiser and EMA start
    // fresh.
    const Checkpoint init = load_checkpoint(config.train.init_from);
    const bool ema_weights = config.train.init_from_weights == "ema";
    load_initial_weights(model, ema_weights ? init.ema : init.model, config.train.init_from_modules,
                         config.train.init_from + (ema_weights ? " [ema]" : " [model]"));
    ema = Ema(config.ema, model);
    if (!quiet)
      std::fprintf(stderr, "initialised from %s (step %lld, %s weights)\n", config.train.init_from.c_str(),
                   static_cast<long long>(init.step), config.train.init_from_weights.c_str());
  }
  if (step == 0 && task.fit_before_training()) ema = Ema(config.ema, model);
  if (group) {  // every rank starts from rank 0's weights
    std::vector<torch::Tensor> tensors;
    for (auto& [name, tensor] : state_dict(model)) tensors.push_back(tensor);
    group->broadcast_from_first(tensors);
    group->attach(model.parameters());  // gradients averaged while backward runs
  }
  task.start_at(step);
  const int64_t total = config.train.steps;
  const int64_t stop = max_steps_this_call > 0 ? std::min(total, step + max_steps_this_call) : total;
  std::unique_ptr<MetricsWriter> metrics, progress_rows;
  if (writer) {
    metrics = std::make_unique<MetricsWriter>((run_dir / "metrics").string());
    // Rows a stopped process wrote after its last checkpoint (all of them if it had none yet) are written again.
    metrics->drop_rows_after(static_cast<double>(step));
    MetricsWriter((run_dir / "eval_progress").string()).drop_rows_after(static_cast<double>(step));
  }
  const int64_t ranks = group ? group->world_size() : 1;
  auto evaluate_now = [&]() {
    // Building the copy initialises weights from the global generator: its state is restored afterwards.
    at::Generator torch_default = at::detail::getDefaultCPUGenerator();
    const auto saved_state = torch_default.get_state();
    const auto t0 = std::chrono::steady_clock::now();
    auto eval_model = task.make_model_copy();
    ema.copy_to(*eval_model);
    eval_model->eval();
    const auto rows = periodic(*eval_model);
    torch_default.set_state(saved_state);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!progress_rows) progress_rows = std::make_unique<MetricsWriter>((run_dir / "eval_progress").string());
    for (auto row : rows) {
      std::string line = fmt::format("eval at step {}:", step);
      for (const auto& [key, value] : row) line += fmt::format(" {} {:.5g}", key, value);
      if (!quiet) std::fprintf(stderr, "\n%s (%.1f s)\n", line.c_str(), seconds);
      row.insert(row.begin(), {"step", static_cast<double>(step)});
      progress_rows->write(row);
    }
  };
  const bool evaluate_periodically = writer && periodic && config.train.eval_every > 0;
  Progress progress(config.name + " train", total, step, 10.0, stderr);
  TrainOutcome outcome;
  double loss_sum = 0.0, last_grad_norm = 0.0;
  int64_t loss_count = 0;
  bool logged = false;  // a metrics row (and so a loss) exists in this call
  auto interval_start = std::chrono::steady_clock::now();
  model.train();

  while (step < stop) {
    const double lr = warmup_cosine_lr(config.optim.lr, step, config.optim.warmup_steps, total);
    set_lr(optimizer, lr_scales, lr, step);
    optimizer.zero_grad();
    BatchShard shard;
    at::Generator own;
    if (group) {
      // Draws of this rank alone, and LibTorch's global generator, from the seed, the step and the rank.
      shard.index = group->rank();
      shard.count = group->world_size();
      own = make_cpu_generator(derive_seed(config.seed, "rank", static_cast<uint64_t>(step * ranks + shard.index)));
      shard.own = &own;
      at::Generator torch_default = at::detail::getDefaultCPUGenerator();
      torch_default.set_current_seed(
          derive_seed(config.seed, "rank_default", static_cast<uint64_t>(step * ranks + shard.index)));
    }
    const torch::Tensor loss = task.loss(generator, shard);
    DND_CHECK(loss.dim() == 0, "task loss must be a scalar, got ", loss.sizes());
    loss.backward();
    if (group) group->average_gradients();
    // A non-finite loss or gradient stops the run before the optimiser and the EMA touch the weights (the
    // last checkpoint stays as it was); the mean over the ranks, so that every rank stops at the same step.
    const double loss_value = group ? group->mean(loss.item<double>()) : loss.item<double>();
    last_grad_norm = config.optim.grad_clip_norm > 0
                         ? torch::nn::utils::clip_grad_norm_(model.parameters(), config.optim.grad_clip_norm)
                         : global_grad_norm(model);
    DND_CHECK(std::isfinite(loss_value) && std::isfinite(last_grad_norm), "at step ", step + 1, " the loss is ",
              loss_value, " and the gradient norm ", last_grad_norm,
              ": the step is not taken; lower optim.lr or set optim.grad_clip_norm");
    adamw_step(optimizer);
    ema.update(model);
    ++step;
    loss_sum += loss_value;
    ++loss_count;

    if (step % config.train.log_every == 0 || step == stop) {
      const auto now = std::chrono::steady_clock::now();
      const double seconds = std::chrono::duration<double>(now - interval_start).count();
      outcome.last_loss = loss_sum / static_cast<double>(loss_count);
      logged = true;
      if (metrics) {
        MetricRow row{{"step", static_cast<double>(step)},
                      {"loss", outcome.last_loss},
                      {"lr", lr},
                      {"grad_norm", last_grad_norm},
                      {"samples_per_s", seconds > 0 ? loss_count * task.batch_size() * ranks / seconds : 0.0}};
        for (auto& value : task.monitored_values()) row.push_back(std::move(value));
        metrics->write(row);
      }
      loss_sum = 0.0;
      loss_count = 0;
      interval_start = now;
    }
    if (step % config.train.checkpoint_every == 0 || step == stop) save();
    if (evaluate_periodically && step % config.train.eval_every == 0) evaluate_now();
    // No loss is shown before the first metrics row exists.
    if (!quiet) progress.update(step, logged ? fmt::format("loss {:.4f}", outcome.last_loss) : std::string());
  }
  if (!quiet) progress.finish(logged ? fmt::format("loss {:.4f}", outcome.last_loss) : std::string());

  outcome.steps_done = step;
  outcome.finished = step >= total;
  outcome.checkpoint_path = ckpt_path;
  outcome.rank = environment.rank;
  if (!writer) return outcome;
  if (!fs::exists(ckpt_path)) save();  // train.steps 0: the initial weights (and what is fitted below)
  if (outcome.finished) {
    auto eval_model = task.make_model_copy();
    ema.copy_to(*eval_model);
    eval_model->eval();
    if (fitted.empty()) {
      fitted = task.fit_after_training(*eval_model);
      if (!fitted.empty()) save();
    }
    at::Generator eval_generator = make_cpu_generator(derive_seed(config.seed, "eval"));
    if (final_evaluation) outcome.evaluation = final_evaluation(*eval_model, eval_generator);
    for (const char* ext : {".csv", ".jsonl"})
      fs::remove(run_dir / (std::string("eval") + ext));  // one evaluation per file
    MetricsWriter eval_rows((run_dir / "eval").string());
    for (const auto& row : outcome.evaluation) eval_rows.write(row);
  }
  return outcome;
}

}  // namespace dnd::train
