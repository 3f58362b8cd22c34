#include "eval/kitti_eval.h"

#include <fmt/format.h>
#include <torch/torch.h>
#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "eval/plots.h"
#include "src/core/atomic_file.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/constants.h"
#include "src/core/rng.h"
#include "src/filters/dead_reckoning.h"
#include "src/filters/kitti_dnd_filter.h"
#include "src/filters/kitti_methods.h"

namespace dnd::eval {
namespace {

namespace fs = std::filesystem;

struct MethodRun {
  std::string label;
  std::vector<KittiWindowError> errors;
  torch::Tensor estimates;  // (T, windows, 5)
  bool has_belief = false;
  BeliefScores belief;
};

// The first window of every method against the truth: (x, y) in metres, start and end marked.
void plot_first_window(const std::vector<MethodRun>& runs, const torch::Tensor& truth, const std::string& dir) {
  auto series = [](const std::string& label, const torch::Tensor& states) {
    const auto xy = states.slice(1, 0, 2).to(torch::kCPU, torch::kFloat64).contiguous();
    PlotSeries s{label, {}, {}};
    const auto a = xy.accessor<double, 2>();
    for (int64_t i = 0; i < xy.size(0); ++i) {
      s.x.push_back(a[i][0]);
      s.y.push_back(a[i][1]);
    }
    return s;
  };
  std::vector<PlotSeries> methods;
  for (const auto& r : runs) {
    methods.push_back(series(r.label, torch::cat({truth.slice(0, 0, 1), r.estimates.select(1, 0).to(truth.device())}, 0)));
  }
  plot_paths_metres(dir, "trajectories", "the first evaluation window: every method against the truth",
                    series("truth", truth), methods);
}

}  // namespace

models::KittiModel load_kitti_model(const std::string& path, bool use_raw, Config* config_out,
                                    const std::vector<std::string>& overrides) {
  const Checkpoint c = load_checkpoint(path);
  const Config config = parse_config(c.config_yaml, path + " [config]", overrides);
  require_task(config, Task::kKitti, path);
  auto model = filters::make_kitti_model(config);
  load_checkpoint_weights(*model, c, use_raw, path);
  model->to(torch::Device(config.runtime.device));
  if (config_out) *config_out = config;
  return model;
}

KittiMethodScore kitti_method_score(const std::string& method, const std::vector<KittiWindowError>& errors) {
  KittiMethodScore s{method, 0, 0, static_cast<int64_t>(errors.size())};
  for (const auto& e : errors) {
    s.m_per_m += e.m_per_m();
    s.deg_per_m += e.deg_per_m();
  }
  if (!errors.empty()) {
    s.m_per_m /= static_cast<double>(errors.size());
    s.deg_per_m /= static_cast<double>(errors.size());
  }
  return s;
}

KittiWindowError kitti_window_error(const torch::Tensor& estimates, const torch::Tensor& truth) {
  DND_CHECK(estimates.dim() == 2 && estimates.size(1) == 5 && truth.dim() == 2 &&
                truth.size(0) == estimates.size(0) + 1 && truth.size(1) == 5,
            "kitti_window_error: estimates (T, 5) and truth (T + 1, 5) expected, got ", estimates.sizes(),
            " and ", truth.sizes());
  const auto e = estimates.to(torch::kFloat64).cpu(), g = truth.to(torch::kFloat64).cpu();
  const int64_t T = e.size(0);
  KittiWindowError w;
  w.translation_m = (e[T - 1].slice(0, 0, 2) - g[T].slice(0, 0, 2)).norm().item<double>();
  w.rotation_deg =
      std::abs(datasets::wrap_angle(e[T - 1][2].item<double>() - g[T][2].item<double>())) * kDegreesPerRadian;
  const auto steps = g.slice(0, 1).slice(1, 0, 2) - g.slice(0, 0, T).slice(1, 0, 2);
  w.path_length_m = steps.norm(2, 1).sum().item<double>();
  DND_CHECK(w.path_length_m > 0, "kitti_window_error: the window does not move (path length 0)");
  return w;
}

std::vector<KittiWindowError> evaluate_kitti_windows(filters::Filter& filter,
                                                     const std::vector<datasets::KittiTrajectory>& trajectories,
                                                     const std::vector<datasets::KittiWindow>& windows,
                                                     torch::Tensor* estimates_out, BeliefScores* belief) {
  DND_CHECK(!windows.empty(), "evaluate_kitti_windows: no windows");
  const int64_t length = windows.front().length;
  std::vector<torch::Tensor> initial, truth;
  for (const auto& w : windows) {
    DND_CHECK(w.length == length, "evaluate_kitti_windows: windows of unequal length");
    const auto& t = trajectories[static_cast<size_t>(w.trajectory)];
    truth.push_back(t.state.slice(0, w.start, w.start + length));
    initial.push_back(t.state[w.start]);
  }
  filter.reset(torch::stack(initial, 0));
  std::vector<torch::Tensor> states;
  for (int64_t i = 1; i < length; ++i) {
    std::vector<torch::Tensor> obs;
    for (const auto& w : windows) {
      obs.push_back(trajectories[static_cast<size_t>(w.trajectory)].observations(w.start + i, w.start + i + 1));
    }
    const auto step = filter.step(torch::cat(obs, 0));
    states.push_back(step.mean.cpu());
    if (belief && filter.has_belief()) {
      std::vector<torch::Tensor> truth_i;
      for (const auto& t : truth) truth_i.push_back(t[i].slice(0, 3, 5));
      const auto [mean, covariance] = belief_gaussian(step, 3, filter.name());
      score_gaussian_beliefs(mean, covariance, torch::stack(truth_i, 0), *belief);
    }
  }
  const auto estimates = torch::stack(states, 0);  // (T, windows, 5)
  std::vector<KittiWindowError> errors;
  for (size_t k = 0; k < windows.size(); ++k) {
    errors.push_back(kitti_window_error(estimates.select(1, static_cast<int64_t>(k)), truth[k]));
  }
  if (estimates_out) *estimates_out = estimates;
  return errors;
}

std::string kitti_dnd_label(const Config& config) {
  if (!filters::kitti_method(config.kitti.method).parts.diffusion_update) return filters::kitti_method_label(config);
  return fmt::format("DnD ({}L, K = {}, after stage {})", config.model.unet.down_dims.size(),
                     config.diffusion.num_steps, config.train.stage);
}

KittiFoldResult evaluate_kitti_fold(const Config& config, const std::string& sensor_checkpoint,
                                    const std::vector<LabelledCheckpoint>& dnd_checkpoints, bool use_raw,
                                    const std::string& out_dir, const std::string& split) {
  const auto t0 = std::chrono::steady_clock::now();
  const auto fold = datasets::kitti_fold(config.kitti.data.folds, config.kitti.data.fold,
                                         config.kitti.data.val_sequences);
  DND_CHECK(split == "test" || split == "val", "evaluate_kitti_fold: the split is test or val, not ", split);
  const auto sequences = split == "test" ? std::vector<std::string>{fold.test} : fold.val;
  DND_CHECK(!sequences.empty(), "kitti: fold ", fold.index, " has no validation sequence (kitti.data.val_sequences = 0)");
  const datasets::KittiReader reader(config.kitti.data);
  const auto test = reader.load_all(sequences);
  const auto windows = datasets::disjoint_windows(test, config.kitti.data.eval_window);
  DND_CHECK(!windows.empty(), "kitti: the ", split, " sequences of fold ", fold.index,
            " are shorter than one evaluation window of ", config.kitti.data.eval_window,
            " samples (kitti.data.eval_window)");
  std::vector<MethodRun> runs;
  auto run_filter = [&](const std::string& label, filters::Filter& filter) {
    MethodRun r{label, {}, {}, filter.has_belief(), {}};
    r.errors = evaluate_kitti_windows(filter, test, windows, &r.estimates, &r.belief);
    runs.push_back(std::move(r));
  };
  // `name`: the filter of the checkpoint's own kitti.method when empty.
  auto run_method = [&](const std::string& label, const std::string& checkpoint, const std::string& name,
                        const std::vector<std::string>& overrides) {
    Config model_config = config;
    models::KittiModel model = load_kitti_model(checkpoint, use_raw, &model_config, overrides);
    model_config.kitti.data.dt = config.kitti.data.dt;
    const auto filter = filters::make_kitti_filter(name.empty() ? name_of(model_config.kitti.method) : name, model,
                                                   model_config, derive_seed(config.seed, "eval/kitti"));
    run_filter(label, *filter);
  };
  filters::DeadReckoning dead(std::make_shared<filters::Unicycle>(config.kitti.data.dt), 0, false);
  run_filter("dead reckoning (process model alone)", dead);
  if (!sensor_checkpoint.empty()) {
    run_method("sensor alone (CNN velocities integrated)", sensor_checkpoint, "sensor", {});
  }
  for (const auto& c : dnd_checkpoints) run_method(c.label, c.path, c.filter, c.overrides);

  KittiFoldResult result;
  result.fold = fold.index;
  for (const auto& q : sequences) result.test_sequence += (result.test_sequence.empty() ? "" : " ") + q;
  for (const auto& r : runs) {
    result.methods.push_back(kitti_method_score(r.label, r.errors));
    result.methods.back().has_belief = r.has_belief;
    result.methods.back().belief = r.belief;
  }
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (out_dir.empty()) return result;

  fs::create_directories(out_dir);
  write_file_atomically((fs::path(out_dir) / "windows.csv").string(), [&](std::ostream& os) {
    os << "method,trajectory,start,translation_m,rotation_deg,path_length_m,m_per_m,deg_per_m\n";
    for (const auto& r : runs) {
      for (size_t k = 0; k < windows.size(); ++k) {
        const auto& e = r.errors[k];
        os << fmt::format("\"{}\",{},{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f}\n", r.label,
                          test[static_cast<size_t>(windows[k].trajectory)].name(), windows[k].start, e.translation_m,
                          e.rotation_deg, e.path_length_m, e.m_per_m(), e.deg_per_m());
      }
    }
  });
  write_file_atomically((fs::path(out_dir) / "result.json").string(),
                        [&](std::ostream& os) { os << kitti_fold_result_json(result).dump(2) << "\n"; });
  write_text_atomically((fs::path(out_dir) / "result.md").string(), kitti_fold_markdown(result));
  const auto& first = windows.front();
  plot_first_window(runs, test[static_cast<size_t>(first.trajectory)].state.slice(0, first.start, first.start + first.length),
                    out_dir);
  return result;
}

std::string stage0_ancestor(const std::string& checkpoint) {
  std::string ancestor = checkpoint;
  for (Config c = parse_config(load_checkpoint(checkpoint).config_yaml, checkpoint + " [config]"); c.train.stage != 0;) {
    if (c.train.init_from.empty() || !fs::exists(c.train.init_from)) return "";
    ancestor = c.train.init_from;
    c = parse_config(load_checkpoint(ancestor).config_yaml, ancestor + " [config]");
  }
  return ancestor;
}

std::pair<KittiFoldResult, std::string> evaluate_kitti_checkpoint(const std::string& checkpoint, bool use_raw,
                                                                  std::string out_dir, const std::string& split,
                                                                  const std::vector<std::string>& overrides) {
  const Config config = parse_config(load_checkpoint(checkpoint).config_yaml, checkpoint + " [config]", overrides);
  require_task(config, Task::kKitti, checkpoint);
  if (out_dir.empty())
    out_dir = (fs::path(checkpoint).parent_path().parent_path() / (split == "test" ? "eval" : "eval_" + split)).string();
  const std::string sensor = stage0_ancestor(checkpoint);
  if (!sensor.empty()) std::fprintf(stderr, "sensor alone: the velocity head of %s\n", sensor.c_str());
  std::vector<LabelledCheckpoint> dnd_checkpoints;
  if (config.train.stage >= 1)  // not the sensor alone
    dnd_checkpoints.push_back({kitti_dnd_label(config), checkpoint, overrides});
  return {evaluate_kitti_fold(config, sensor, dnd_checkpoints, use_raw, out_dir, split), out_dir};
}

std::string kitti_fold_markdown(const KittiFoldResult& r) {
  std::string out = fmt::format(
      "Fold {} (held-out sequence {}):\n\n| method | m/m | deg/m | windows | (v, ω) NLL | 1σ | 2σ |\n"
      "|---|---|---|---|---|---|---|\n",
      r.fold, r.test_sequence);
  for (const auto& m : r.methods) {
    out += fmt::format("| {} | {:.4f} | {:.4f} | {} | ", m.method, m.m_per_m, m.deg_per_m, m.windows);
    out += m.has_belief ? fmt::format("{:.2f} | {:.0f} % | {:.0f} % |\n", m.belief.nll(), 100 * m.belief.coverage_1sigma(),
                                      100 * m.belief.coverage_2sigma())
                        : std::string("– | – | – |\n");
  }
  return out + "\nThe belief columns score each step's Gaussian of (v, ω) against the truth (eval/belief_scores.h; "
               "ideal coverage 39 % and 86 %); – : the filter states no belief.\n";
}

nlohmann::json kitti_fold_result_json(const KittiFoldResult& result) {
  nlohmann::json json{{"fold", result.fold}, {"test_sequence", result.test_sequence}, {"seconds", result.seconds},
                      {"methods", nlohmann::json::array()}};
  for (const auto& m : result.methods) {
    json["methods"].push_back(
        {{"method", m.method}, {"m_per_m", m.m_per_m}, {"deg_per_m", m.deg_per_m}, {"windows", m.windows}});
    if (m.has_belief) json["methods"].back()["belief_v_omega"] = belief_sums_json(m.belief);
  }
  return json;
}

KittiFoldResult kitti_fold_result_from_json(const nlohmann::json& root, const std::string& origin) {
  KittiFoldResult r;
  try {
    r.fold = root.at("fold").get<int64_t>();
    r.test_sequence = root.at("test_sequence").get<std::string>();
    r.seconds = root.at("seconds").get<double>();
    for (const auto& m : root.at("methods")) {
      r.methods.push_back({m.at("method").get<std::string>(), m.at("m_per_m").get<double>(),
                           m.at("deg_per_m").get<double>(), m.at("windows").get<int64_t>()});
      if (m.contains("belief_v_omega")) {
        r.methods.back().has_belief = true;
        r.methods.back().belief = belief_sums_from_json(m.at("belief_v_omega"), origin);
      }
    }
  } catch (const nlohmann::json::exception& e) {
    throw Error(str_cat(origin, ": malformed fold result (", e.what(), ")"));
  }
  return r;
}

KittiFoldResult read_kitti_fold_result(const std::string& path) {
  std::ifstream in(path);
  DND_CHECK(in, path, ": cannot open the fold result; delete it to rerun the fold");
  try {
    return kitti_fold_result_from_json(nlohmann::json::parse(in), path);
  } catch (const nlohmann::json::exception& e) {
    throw Error(str_cat(path, ": malformed fold result (", e.what(), "); delete it to rerun the fold"));
  }
}

std::vector<KittiCrossvalRow> aggregate_kitti_folds(const std::vector<KittiFoldResult>& folds) {
  std::vector<KittiCrossvalRow> rows;
  for (const auto& f : folds) {
    for (const auto& m : f.methods) {
      if (std::none_of(rows.begin(), rows.end(), [&](const auto& r) { return r.method == m.method; })) {
        rows.push_back({m.method, 0, 0, 0, 0, 0});
      }
    }
  }
  for (auto& row : rows) {
    std::vector<double> a, b;
    for (const auto& f : folds) {
      for (const auto& m : f.methods) {
        if (m.method == row.method) {
          a.push_back(m.m_per_m);
          b.push_back(m.deg_per_m);
        }
      }
    }
    const auto stats = [](const std::vector<double>& v, double& mean, double& se) {
      const double n = static_cast<double>(v.size());
      mean = 0;
      for (const double x : v) mean += x / n;
      double var = 0;
      for (const double x : v) var += (x - mean) * (x - mean) / n;  // population variance
      se = std::sqrt(var) / std::sqrt(n);
    };
    stats(a, row.m_per_m, row.m_per_m_se);
    stats(b, row.deg_per_m, row.deg_per_m_se);
    row.folds = static_cast<int64_t>(a.size());
  }
  return rows;
}

std::string crossval_markdown(const std::vector<KittiCrossvalRow>& rows, const std::vector<KittiFoldResult>& folds) {
  std::string out = "| method | m/m | deg/m | folds |\n|---|---|---|---|\n";
  for (const auto& r : rows) {
    out += fmt::format("| {} | {:.4f} ± {:.4f} | {:.4f} ± {:.4f} | {} |\n", r.method, r.m_per_m, r.m_per_m_se,
                       r.deg_per_m, r.deg_per_m_se, r.folds);
  }
  out += "\nMean over folds ± standard error over folds (population std / sqrt(n)). Per fold (m/m):\n\n| fold | test |";
  for (const auto& r : rows) out += " " + r.method + " |";
  out += "\n|---|---|";
  for (size_t i = 0; i < rows.size(); ++i) out += "---|";
  out += "\n";
  for (const auto& f : folds) {
    out += fmt::format("| {} | {} |", f.fold, f.test_sequence);
    for (const auto& r : rows) {
      const auto it = std::find_if(f.methods.begin(), f.methods.end(), [&](const auto& m) { return m.method == r.method; });
      out += it == f.methods.end() ? " - |" : fmt::format(" {:.4f} |", it->m_per_m);
    }
    out += "\n";
  }
  return out;
}

std::string crossval_json(const std::vector<KittiCrossvalRow>& rows, const std::vector<KittiFoldResult>& folds) {
  nlohmann::json json{{"methods", nlohmann::json::array()}, {"folds", nlohmann::json::array()}};
  for (const auto& r : rows) {
    json["methods"].push_back({{"method", r.method},
                               {"m_per_m", r.m_per_m},
                               {"m_per_m_se", r.m_per_m_se},
                               {"deg_per_m", r.deg_per_m},
                               {"deg_per_m_se", r.deg_per_m_se},
                               {"folds", r.folds}});
  }
  for (const auto& f : folds) {
    nlohmann::json fold{{"fold", f.fold}, {"test_sequence", f.test_sequence}, {"methods", nlohmann::json::array()}};
    for (const auto& m : f.methods) {
      fold["methods"].push_back({{"method", m.method}, {"m_per_m", m.m_per_m}, {"deg_per_m", m.deg_per_m}});
    }
    json["folds"].push_back(fold);
  }
  return json.dump(2) + "\n";
}

void write_crossval_plot(const std::vector<KittiFoldResult>& folds, const std::string& dir) {
  const auto rows = aggregate_kitti_folds(folds);
  std::vector<std::string> categories, methods;
  for (const auto& f : folds) categories.push_back(f.test_sequence);
  for (const auto& r : rows) methods.push_back(r.method);
  std::vector<BarPanel> panels{{"m/m", {}, {}}, {"deg/m", {}, {}}};
  for (const auto& method : methods) {
    for (auto& p : panels) p.values.emplace_back();
    for (const auto& f : folds) {
      double m_per_m = std::nan(""), deg_per_m = std::nan("");
      for (const auto& m : f.methods) {
        if (m.method == method) {
          m_per_m = m.m_per_m;
          deg_per_m = m.deg_per_m;
        }
      }
      panels[0].values.back().push_back(m_per_m);
      panels[1].values.back().push_back(deg_per_m);
    }
  }
  plot_grouped_bars(dir, "crossval", "cross-validation: every method per held-out sequence", categories, methods,
                    panels);
}

}  // namespace dnd::eval
