#include "src/core/config.h"

#include <fmt/format.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "src/core/check.h"

namespace dnd {
namespace {

namespace fs = std::filesystem;

std::string join_path(const std::string& prefix, const std::string& key) {
  return prefix.empty() ? key : prefix + "." + key;
}

std::string describe(const YAML::Node& node) {
  if (node.IsNull()) return "null";
  if (node.IsSequence()) return "a list";
  if (node.IsMap()) return "a map";
  return "'" + node.Scalar() + "'";
}

template <class T>
T scalar_as(const YAML::Node& node, const std::string& path, const char* expected) {
  if (!node.IsScalar()) throw ConfigError(path, str_cat("expected ", expected, ", got ", describe(node)));
  try {
    return node.as<T>();
  } catch (const YAML::BadConversion&) {
    throw ConfigError(path, str_cat("expected ", expected, ", got ", describe(node)));
  }
}

void read_value(const YAML::Node& n, const std::string& p, bool& v) {
  v = scalar_as<bool>(n, p, "true or false");
}
void read_value(const YAML::Node& n, const std::string& p, int64_t& v) {
  v = scalar_as<int64_t>(n, p, "an integer");
}
void read_value(const YAML::Node& n, const std::string& p, uint64_t& v) {
  const auto s = scalar_as<int64_t>(n, p, "a non-negative integer");
  if (s < 0) throw ConfigError(p, str_cat("expected a non-negative integer, got ", s));
  v = static_cast<uint64_t>(s);
}
void read_value(const YAML::Node& n, const std::string& p, double& v) {
  v = scalar_as<double>(n, p, "a number");
  // NaN would pass every range check below (each comparison with NaN is false); no field takes inf.
  if (!std::isfinite(v)) throw ConfigError(p, str_cat("expected a finite number, got ", n.as<std::string>()));
}
void read_value(const YAML::Node& n, const std::string& p, std::string& v) {
  v = scalar_as<std::string>(n, p, "a string");
}
template <class T>
void read_value(const YAML::Node& n, const std::string& p, std::vector<T>& v) {
  if (!n.IsSequence()) throw ConfigError(p, str_cat("expected a list such as [1, 2], got ", describe(n)));
  std::vector<T> out(n.size());
  for (size_t i = 0; i < n.size(); ++i) read_value(n[i], str_cat(p, "[", i, "]"), out[i]);
  v = std::move(out);
}

// Walks a struct's fields and fills them from a YAML map; keys the struct does not list are errors.
class YamlReader {
 public:
  YamlReader(YAML::Node node, std::string prefix) : node_(std::move(node)), prefix_(std::move(prefix)) {}

  template <class T>
  void field(const char* key, T& value, const char* /*doc*/) {
    known_.push_back(key);
    const YAML::Node child = node_[key];
    if (child) read_value(child, join_path(prefix_, key), value);
  }

  void choice(const char* key, std::string& value, std::initializer_list<const char*> allowed,
              const char* doc) {
    field(key, value, doc);
    if (std::none_of(allowed.begin(), allowed.end(), [&](const char* a) { return value == a; })) {
      std::string list;
      for (const char* a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      throw ConfigError(join_path(prefix_, key), str_cat("'", value, "' is not one of: ", list));
    }
  }

  template <class S>
  void section(const char* key, S& value) {
    known_.push_back(key);
    const YAML::Node child = node_[key];
    if (!child) return;
    const std::string path = join_path(prefix_, key);
    if (!child.IsMap()) throw ConfigError(path, str_cat("expected a map of settings, got ", describe(child)));
    YamlReader sub(child, path);
    value.visit(sub);
    sub.reject_unknown_keys();
  }

  void reject_unknown_keys() const {
    for (const auto& kv : node_) {
      const auto key = kv.first.as<std::string>();
      if (std::find(known_.begin(), known_.end(), key) == known_.end()) {
        std::string list;
        for (const auto& k : known_) list += (list.empty() ? "" : ", ") + k;
        throw ConfigError(join_path(prefix_, key), str_cat("unknown key; allowed here: ", list));
      }
    }
  }

 private:
  YAML::Node node_;
  std::string prefix_;
  std::vector<std::string> known_;
};

std::string format_number(double v) {
  return fmt::format("{}", v);
}

// Walks a struct's fields and writes them as YAML.
class YamlWriter {
 public:
  YamlWriter(YAML::Emitter& out, bool with_docs) : out_(out), with_docs_(with_docs) {}

  template <class T>
  void field(const char* key, const T& value, const char* doc) {
    out_ << YAML::Key << key << YAML::Value;
    write(value);
    if (with_docs_) out_ << YAML::Comment(doc);
  }
  void choice(const char* key, const std::string& value, std::initializer_list<const char*> allowed,
              const char* doc) {
    std::string d = doc;
    d += " (";
    for (const char* a : allowed) d += std::string(a) + (a == *(allowed.end() - 1) ? ")" : " | ");
    field(key, value, d.c_str());
  }
  template <class S>
  void section(const char* key, S& value) {
    out_ << YAML::Key << key << YAML::Value << YAML::BeginMap;
    value.visit(*this);
    out_ << YAML::EndMap;
  }

 private:
  void write(bool v) { out_ << (v ? "true" : "false"); }
  void write(int64_t v) { out_ << v; }
  void write(uint64_t v) { out_ << v; }
  void write(double v) { out_ << format_number(v); }
  void write(const std::string& v) { out_ << YAML::DoubleQuoted << v; }
  template <class T>
  void write(const std::vector<T>& v) {
    out_ << YAML::Flow << YAML::BeginSeq;
    for (const auto& x : v) write(x);
    out_ << YAML::EndSeq;
  }

  YAML::Emitter& out_;
  bool with_docs_;
};

YAML::Node merge(const YAML::Node& base, const YAML::Node& over) {
  if (!base.IsMap() || !over.IsMap()) return YAML::Clone(over);
  YAML::Node result = YAML::Clone(base);
  for (const auto& kv : over) {
    const auto key = kv.first.as<std::string>();
    const YAML::Node existing = base[key];
    result[key] = existing ? merge(existing, kv.second) : YAML::Clone(kv.second);
  }
  return result;
}

YAML::Node parse_yaml_text(const std::string& text, const std::string& origin) {
  try {
    YAML::Node node = YAML::Load(text);
    if (node.IsNull()) return YAML::Node(YAML::NodeType::Map);
    if (!node.IsMap()) throw ConfigError("", str_cat(origin, ": the top level must be a map of settings"));
    return node;
  } catch (const YAML::ParserException& e) {
    throw ConfigError(
        "", str_cat(origin, ":", e.mark.line + 1, ":", e.mark.column + 1, ": YAML syntax error: ", e.msg));
  }
}

std::string read_text_file(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw ConfigError("", str_cat("cannot open config file '", path.string(), "': check the path"));
  std::stringstream buffer;
  buffer << in.rdbuf();
  return buffer.str();
}

// Replaces `extends` by the merged content of the file it names, recursively; `chain` detects cycles.
YAML::Node resolve_extends(YAML::Node node, const fs::path& base_dir, const std::string& origin,
                           std::vector<std::string>& chain) {
  const YAML::Node parent_name = node["extends"];
  if (!parent_name) return node;
  if (!parent_name.IsScalar())
    throw ConfigError("extends", str_cat(origin, ": expected a file name, got ", describe(parent_name)));
  const fs::path parent_path = fs::weakly_canonical(base_dir / parent_name.as<std::string>());
  if (std::find(chain.begin(), chain.end(), parent_path.string()) != chain.end()) {
    throw ConfigError("extends", str_cat(origin, ": extends cycle through '", parent_path.string(), "'"));
  }
  if (!fs::exists(parent_path)) {
    throw ConfigError("extends",
                      str_cat(origin, ": extended file '", parent_path.string(), "' does not exist"));
  }
  chain.push_back(parent_path.string());
  YAML::Node parent = parse_yaml_text(read_text_file(parent_path), parent_path.string());
  parent = resolve_extends(parent, parent_path.parent_path(), parent_path.string(), chain);
  node.remove("extends");
  return merge(parent, node);
}

std::vector<std::string> split_path(const std::string& path) {
  std::vector<std::string> keys;
  std::stringstream ss(path);
  for (std::string k; std::getline(ss, k, '.');) {
    if (k.empty()) throw ConfigError(path, "empty key in override path");
    keys.push_back(k);
  }
  return keys;
}

// The map that holds the last of `keys` (missing sections on the way are created); throws naming `path`
// where a key on the way is not a section. Nodes are copied, never assigned: YAML::Node is a handle, and
// assigning one rebinds what it refers to.
YAML::Node section_of(const YAML::Node& root, const std::vector<std::string>& keys, const std::string& path) {
  std::vector<YAML::Node> nodes{root};
  for (size_t i = 0; i + 1 < keys.size(); ++i) {
    YAML::Node child = nodes.back()[keys[i]];
    if (child && !child.IsMap()) {
      throw ConfigError(path,
                        str_cat("'", keys[i], "' is not a section, so it has no key '", keys[i + 1], "'"));
    }
    if (!child) nodes.back()[keys[i]] = YAML::Node(YAML::NodeType::Map);
    nodes.push_back(nodes.back()[keys[i]]);
  }
  return nodes.back();
}

void apply_override(YAML::Node& root, const std::string& assignment) {
  const auto eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0) {
    throw ConfigError("", str_cat("override '", assignment, "' must look like key.path=value"));
  }
  const std::string path = assignment.substr(0, eq);
  YAML::Node value;
  try {
    value = YAML::Load(assignment.substr(eq + 1));
  } catch (const YAML::ParserException& e) {
    throw ConfigError(path, str_cat("override value is not valid YAML: ", e.msg));
  }
  const auto keys = split_path(path);
  section_of(root, keys, path)[keys.back()] = value;
}

// Keys that were renamed, old path -> new path. A config (or a checkpoint's stored config) that still uses
// an old key is read as if it used the new one, with a note on stderr; giving both is an error.
constexpr std::pair<const char*, const char*> kRenamedKeys[] = {
    {"kitti.bptt_trains_sensor", "train.bptt_trains_encoder"},
};

void migrate_renamed_keys(YAML::Node& root) {
  for (const auto& [old_path, new_path] : kRenamedKeys) {
    const auto old_keys = split_path(old_path), new_keys = split_path(new_path);
    std::vector<YAML::Node> parents{root};  // copies, not assignments (see section_of)
    for (size_t i = 0; i + 1 < old_keys.size() && parents.back().IsMap(); ++i) {
      const YAML::Node child = parents.back()[old_keys[i]];
      if (!child) break;
      parents.push_back(child);
    }
    YAML::Node parent = parents.back();
    if (parents.size() != old_keys.size() || !parent.IsMap() || !parent[old_keys.back()]) continue;
    YAML::Node target = section_of(root, new_keys, new_path);
    if (target[new_keys.back()]) {
      throw ConfigError(old_path, str_cat("was renamed to '", new_path, "', and both are given; keep only '",
                                          new_path, "'"));
    }
    target[new_keys.back()] = YAML::Clone(parent[old_keys.back()]);
    parent.remove(old_keys.back());
    std::fprintf(stderr, "config: '%s' is now called '%s'; read as that\n", old_path, new_path);
  }
}

Config parse_tree(YAML::Node tree, const std::vector<std::string>& overrides) {
  for (const auto& o : overrides) apply_override(tree, o);
  migrate_renamed_keys(tree);
  Config config;
  YamlReader reader(tree, "");
  config.visit(reader);
  reader.reject_unknown_keys();
  validate(config);
  return config;
}

}  // namespace

Config parse_config(const std::string& yaml_text, const std::string& origin,
                    const std::vector<std::string>& overrides, const std::string& base_dir) {
  std::vector<std::string> chain;
  YAML::Node tree = resolve_extends(parse_yaml_text(yaml_text, origin), base_dir, origin, chain);
  return parse_tree(tree, overrides);
}

Config load_config(const std::string& path, const std::vector<std::string>& overrides) {
  const fs::path p = fs::weakly_canonical(fs::path(path));
  std::vector<std::string> chain{p.string()};
  YAML::Node tree = parse_yaml_text(read_text_file(p), p.string());
  tree = resolve_extends(tree, p.parent_path(), p.string(), chain);
  return parse_tree(tree, overrides);
}

namespace {

void validate_kitti(const KittiConfig& k, const KittiCnnConfig& cnn) {
  const auto& g = k.generator;
  if (g.frames.empty()) throw ConfigError("kitti.generator.frames", "needs at least one sequence");
  for (size_t i = 0; i < g.frames.size(); ++i) {
    if (g.frames[i] < 3) throw ConfigError(str_cat("kitti.generator.frames[", i, "]"), "must be >= 3");
  }
  if (g.image_width < 8 || g.image_height < 8)
    throw ConfigError("kitti.generator.image_width", "image_width and image_height must be >= 8");
  if (!(g.dt > 0)) throw ConfigError("kitti.generator.dt", "must be > 0");
  if (g.speed_std < 0 || g.turn_rate_std < 0 || !(g.speed_time > 0) || !(g.turn_rate_time > 0))
    throw ConfigError("kitti.generator.speed_std", "stds must be >= 0 and correlation times > 0");
  if (!(g.camera_height > 0) || !(g.horizontal_fov > 0 && g.horizontal_fov < 3.0))
    throw ConfigError("kitti.generator.horizontal_fov", "needs camera_height > 0 and 0 < fov < 3 rad");
  const auto& d = k.data;
  if (d.fold < 0 || d.fold >= (d.folds == "kitti10" ? 10 : 11))
    throw ConfigError("kitti.data.fold", str_cat("must be in 0..", d.folds == "kitti10" ? 9 : 10));
  if (d.image_height < 8 || d.image_width < 8)
    throw ConfigError("kitti.data.image_height", "image_height and image_width must be >= 8");
  if (!(d.dt > 0)) throw ConfigError("kitti.data.dt", "must be > 0 (1 = per-frame units)");
  if (d.train_window < 2 || d.train_stride < 1)
    throw ConfigError("kitti.data.train_window", "needs train_window >= 2 and train_stride >= 1");
  if (d.eval_window < 2) throw ConfigError("kitti.data.eval_window", "must be >= 2");
  const auto& x = k.crossval;
  if (x.stages.empty() || x.steps.size() != x.stages.size() || x.lr.size() != x.stages.size()) {
    throw ConfigError("kitti.crossval.steps", "stages, steps and lr need one entry each per stage");
  }
  for (size_t i = 0; i < x.stages.size(); ++i) {
    if (x.stages[i] < 0 || x.stages[i] > 3)
      throw ConfigError(str_cat("kitti.crossval.stages[", i, "]"), "must be 0, 1, 2 or 3");
    if (x.steps[i] < 1) throw ConfigError(str_cat("kitti.crossval.steps[", i, "]"), "must be >= 1");
    if (!(x.lr[i] > 0)) throw ConfigError(str_cat("kitti.crossval.lr[", i, "]"), "must be > 0");
  }
  if (x.parallel < 1) throw ConfigError("kitti.crossval.parallel", "must be >= 1");
  if (!(0 <= k.prior_ground_truth_probability && k.prior_ground_truth_probability <= 1))
    throw ConfigError("kitti.prior_ground_truth_probability", "must be in [0, 1]");
  if (!(k.prior_noise_std >= 0)) throw ConfigError("kitti.prior_noise_std", "must be >= 0");
  const size_t layers = cnn.channels.size();
  if (layers == 0 || cnn.kernels.size() != layers || cnn.strides_h.size() != layers ||
      cnn.strides_w.size() != layers) {
    throw ConfigError("model.kitti_cnn.kernels", "channels, kernels, strides_h, strides_w: one entry per layer");
  }
  if (cnn.hidden_dim < 1 || cnn.feature_dim < 1)
    throw ConfigError("model.kitti_cnn.feature_dim", "hidden_dim and feature_dim must be >= 1");
  if (cnn.dropout < 0 || cnn.dropout >= 1) throw ConfigError("model.kitti_cnn.dropout", "must be in [0, 1)");
}

// Layer widths, kernel sizes and strides: every entry >= 1 (a zero or negative width would build an empty layer).
void check_positive_entries(const std::string& key, const std::vector<int64_t>& values) {
  for (size_t i = 0; i < values.size(); ++i) {
    if (values[i] < 1) throw ConfigError(str_cat(key, "[", i, "]"), str_cat("must be >= 1, got ", values[i]));
  }
}

}  // namespace

void validate(const Config& c) {
  const auto& u = c.model.unet;
  if (c.runtime.device != "cpu" && c.runtime.device != "cuda" && c.runtime.device.rfind("cuda:", 0) != 0) {
    throw ConfigError("runtime.device", str_cat("'", c.runtime.device, "' is not cpu, cuda or cuda:N"));
  }
  if (c.runtime.threads < 0) throw ConfigError("runtime.threads", "must be >= 0 (0 = all cores)");
  if (u.input_dim < 1) throw ConfigError("model.unet.input_dim", "must be >= 1");
  if (u.global_cond_dim < 0) throw ConfigError("model.unet.global_cond_dim", "must be >= 0");
  if (u.step_embed_dim < 4 || u.step_embed_dim % 2 != 0) {
    throw ConfigError("model.unet.step_embed_dim", str_cat("must be even and >= 4, got ", u.step_embed_dim));
  }
  if (u.down_dims.empty())
    throw ConfigError("model.unet.down_dims", "needs at least one level, e.g. [64, 128, 256]");
  check_positive_entries("model.unet.down_dims", u.down_dims);
  check_positive_entries("model.vint.small_cnn_channels", c.model.vint.small_cnn_channels);
  check_positive_entries("model.fusion.hidden_dims", c.model.fusion.hidden_dims);
  for (const auto& [key, values] : {std::pair{"model.kitti_cnn.channels", &c.model.kitti_cnn.channels},
                                    std::pair{"model.kitti_cnn.kernels", &c.model.kitti_cnn.kernels},
                                    std::pair{"model.kitti_cnn.strides_h", &c.model.kitti_cnn.strides_h},
                                    std::pair{"model.kitti_cnn.strides_w", &c.model.kitti_cnn.strides_w}}) {
    check_positive_entries(key, *values);
  }
  if (c.model.vint.encoding_size < 1) throw ConfigError("model.vint.encoding_size", "must be >= 1");
  for (size_t i = 0; i < u.down_dims.size(); ++i) {
    if (u.n_groups < 1 || u.down_dims[i] % u.n_groups != 0) {
      throw ConfigError(
          "model.unet.n_groups",
          str_cat(u.n_groups, " groups do not divide model.unet.down_dims[", i, "] = ", u.down_dims[i]));
    }
  }
  if (u.kernel_size < 1 || u.kernel_size % 2 == 0) {
    throw ConfigError("model.unet.kernel_size", str_cat("must be odd and >= 1, got ", u.kernel_size));
  }
  const auto& vt = c.model.vint;
  if (vt.context_size < 0) throw ConfigError("model.vint.context_size", "must be >= 0");
  if (vt.attention_heads < 1 || vt.encoding_size % vt.attention_heads != 0) {
    throw ConfigError(
        "model.vint.attention_heads",
        str_cat(vt.attention_heads, " heads do not divide model.vint.encoding_size = ", vt.encoding_size));
  }
  if (vt.attention_layers < 1) throw ConfigError("model.vint.attention_layers", "must be >= 1");
  if (vt.ff_dim_factor < 1) throw ConfigError("model.vint.ff_dim_factor", "must be >= 1");
  for (const double p : {vt.transformer_dropout, vt.encoder_dropout, vt.drop_connect_rate}) {
    if (!(0 <= p && p < 1))
      throw ConfigError("model.vint", "dropout and drop-connect rates must be in [0, 1)");
  }
  if (vt.small_cnn_channels.empty())
    throw ConfigError("model.vint.small_cnn_channels", "needs at least one stage");
  const auto& d = c.diffusion;
  if (d.num_steps < 1) throw ConfigError("diffusion.num_steps", "must be >= 1");
  // The U-Net halves the length at every level but the last, so the horizon must survive that many halvings.
  const int64_t factor = int64_t{1} << (u.down_dims.size() - 1);
  if (d.horizon < 1 || d.horizon % factor != 0) {
    throw ConfigError(
        "diffusion.horizon",
        str_cat(d.horizon, " is not divisible by ", factor, " = 2^(len(model.unet.down_dims) - 1) for ",
                u.down_dims.size(), " U-Net levels; use a multiple of ", factor, " or fewer levels"));
  }
  if (d.beta_schedule == "linear" && !(0 < d.beta_start && d.beta_start < d.beta_end && d.beta_end < 1)) {
    throw ConfigError("diffusion.beta_end", "linear schedule needs 0 < beta_start < beta_end < 1");
  }
  if (!(0 < d.max_beta && d.max_beta < 1)) throw ConfigError("diffusion.max_beta", "must be in (0, 1)");
  if (d.clip_range <= 0) throw ConfigError("diffusion.clip_range", "must be > 0");
  if (d.estimate_samples < 1) throw ConfigError("diffusion.estimate_samples", "must be >= 1 (1 = one sample)");
  const auto& e = c.ema;
  if (e.power <= 0) throw ConfigError("ema.power", "must be > 0");
  if (e.inv_gamma <= 0) throw ConfigError("ema.inv_gamma", "must be > 0");
  if (!(0 <= e.min_decay && e.min_decay <= e.max_decay && e.max_decay < 1)) {
    throw ConfigError("ema.max_decay", "needs 0 <= min_decay <= max_decay < 1");
  }
  const auto& o = c.optim;
  if (o.lr <= 0) throw ConfigError("optim.lr", "must be > 0");
  if (o.weight_decay < 0) throw ConfigError("optim.weight_decay", "must be >= 0");
  if (!(0 <= o.beta1 && o.beta1 < 1)) throw ConfigError("optim.beta1", "must be in [0, 1)");
  if (!(0 <= o.beta2 && o.beta2 < 1)) throw ConfigError("optim.beta2", "must be in [0, 1)");
  if (o.warmup_steps < 0) throw ConfigError("optim.warmup_steps", "must be >= 0");
  if (o.grad_clip_norm < 0) throw ConfigError("optim.grad_clip_norm", "must be >= 0 (0 = off)");
  const auto& t = c.train;
  if (t.steps < 0 || (t.steps == 0 && t.init_from.empty()))
    throw ConfigError("train.steps", "must be >= 1 (0 only with train.init_from: fit without training)");
  if (t.batch_size < 1) throw ConfigError("train.batch_size", "must be >= 1");
  if (t.log_every < 1) throw ConfigError("train.log_every", "must be >= 1");
  if (t.checkpoint_every < 1) throw ConfigError("train.checkpoint_every", "must be >= 1");
  if (t.eval_every < 0) throw ConfigError("train.eval_every", "must be >= 0 (0 = no evaluation during training)");
  if (t.eval_max < 0) throw ConfigError("train.eval_max", "must be >= 0 (0 = all)");
  if (t.run_dir.empty()) throw ConfigError("train.run_dir", "must name a folder");
  if (t.stage < (c.task == "kitti" ? 0 : 1) || t.stage > 3) {
    throw ConfigError("train.stage", str_cat("must be 1, 2 or 3 (kitti also 0), got ", t.stage));
  }
  if (t.bptt_window < 1 || t.bptt_windows < 1) throw ConfigError("train.bptt_window", "must be >= 1");
  if (c.task == "disk") {
    const auto& k = c.disk;
    const bool filter_baseline = k.method != "dnd" && k.method != "vint";
    if (filter_baseline && k.use_prediction) {
      throw ConfigError("disk.use_prediction",
                        str_cat("disk.method ", k.method, " sees the frames only: set it to false"));
    }
    // Frames t-6, t-4, t-2, t, and the prediction heatmap where it is used.
    const int64_t tokens = k.data.context_frames + 1 + (k.use_prediction ? 1 : 0);
    if (c.model.vint.context_size + 1 != tokens) {
      throw ConfigError("model.vint.context_size",
                        str_cat("must be ", tokens - 1, " = disk.data.context_frames",
                                k.use_prediction ? " + 1 (the frames plus the prediction heatmap)"
                                                 : " (the frames only, disk.use_prediction false)"));
    }
    if (k.condition_on_prior && (k.method != "dnd" || !k.use_prediction))
      throw ConfigError("disk.condition_on_prior", "applies to disk.method dnd with use_prediction only");
    const auto& b = k.baseline;
    if (b.lstm_hidden < 1 || b.lstm_layers < 1)
      throw ConfigError("disk.baseline.lstm_hidden", "lstm_hidden and lstm_layers must be >= 1");
    if (b.transformer_frames < 1 || b.transformer_layers < 1)
      throw ConfigError("disk.baseline.transformer_frames", "transformer_frames and transformer_layers must be >= 1");
    if (b.transformer_heads < 1 || c.model.vint.encoding_size % b.transformer_heads != 0) {
      throw ConfigError("disk.baseline.transformer_heads",
                        str_cat(b.transformer_heads, " heads do not divide model.vint.encoding_size = ",
                                c.model.vint.encoding_size));
    }
    if (!(b.kf_initial_std > 0) || !(b.kf_jitter >= 0) || !(b.kf_process_std > 0))
      throw ConfigError("disk.baseline.kf_initial_std", "kf_initial_std and kf_process_std must be > 0, kf_jitter >= 0");
    const std::vector<int64_t> stages =
        k.method == "dnd" || k.method == "vint" ? std::vector<int64_t>{1, 2, 3}
        : k.method == "backprop_kf"             ? std::vector<int64_t>{1, 3}
        : k.method == "piecewise_kf"            ? std::vector<int64_t>{1}
                                                : std::vector<int64_t>{3};
    if (std::find(stages.begin(), stages.end(), t.stage) == stages.end()) {
      std::string list;
      for (const auto s : stages) list += (list.empty() ? "" : ", ") + std::to_string(s);
      throw ConfigError("train.stage", str_cat("disk.method ", k.method, " trains in stage ", list, ", got ",
                                               t.stage));
    }
    const int64_t cond = c.model.vint.encoding_size + (c.disk.condition_on_prior ? 2 : 0);
    if (k.method == "dnd" && u.global_cond_dim != cond) {
      throw ConfigError("model.unet.global_cond_dim",
                        str_cat("must equal model.vint.encoding_size", c.disk.condition_on_prior ? " + 2" : "",
                                " = ", cond,
                                c.disk.condition_on_prior ? " (ViNT's output and the prior, disk.condition_on_prior)"
                                                          : ""));
    }
    if (u.input_dim != 2)
      throw ConfigError("model.unet.input_dim", "the disk state is a 2-d position: set it to 2");
  }
  if (c.task == "kitti") {
    const auto& f = c.model.fusion.hidden_dims;
    const int64_t cond = f.empty() ? c.model.kitti_cnn.feature_dim + 5 : f.back();
    if (u.global_cond_dim != cond) {
      throw ConfigError("model.unet.global_cond_dim",
                        str_cat("must equal the fusion output width ", cond,
                                f.empty() ? " (model.kitti_cnn.feature_dim + the 5-d state)"
                                          : " (the last of model.fusion.hidden_dims)"));
    }
    if (u.input_dim != 2)
      throw ConfigError("model.unet.input_dim", "the KITTI update denoises (v, omega): set it to 2");
  }
  validate_kitti(c.kitti, c.model.kitti_cnn);
  if (!(c.toy.mode_std > 0)) throw ConfigError("toy.mode_std", "must be > 0");
  if (c.toy.mode_offset < 0) throw ConfigError("toy.mode_offset", "must be >= 0");
  if (!(c.toy.cond_low < c.toy.cond_high))
    throw ConfigError("toy.cond_high", "needs toy.cond_low < toy.cond_high");
  if (c.toy.eval_samples < 2) throw ConfigError("toy.eval_samples", "must be >= 2");
  const auto& g = c.disk.generator;
  if (g.train_sequences < 0 || g.test_sequences < 0 || g.validation_sequences < 0)
    throw ConfigError("disk.generator.train_sequences", "sequence counts must be >= 0");
  if (g.image_size < 8) throw ConfigError("disk.generator.image_size", "must be >= 8");
  if (g.distractors < 0) throw ConfigError("disk.generator.distractors", "must be >= 0");
  if (!(0 < g.radius_min && g.radius_min < g.radius_max)) {
    throw ConfigError("disk.generator.radius_max", "needs 0 < radius_min < radius_max");
  }
  if (!(0 <= g.position_margin && 2 * g.position_margin < static_cast<double>(g.image_size))) {
    throw ConfigError("disk.generator.position_margin", "must be >= 0 and leave room inside the image");
  }
  if (g.velocity_max < 0 || g.process_noise < 0)
    throw ConfigError("disk.generator.process_noise", "must be >= 0");
  const auto& dd = c.disk.data;
  if (g.frames <= dd.context_frames * dd.frame_spacing) {
    throw ConfigError("disk.generator.frames",
                      str_cat(g.frames, " frames leave no sample after the context of ", dd.context_frames,
                              " x ", dd.frame_spacing, " frames"));
  }
  if (dd.context_frames < 0 || dd.frame_spacing < 1)
    throw ConfigError("disk.data.frame_spacing", "must be >= 1");
  if (dd.prefetch_trajectories < 1) throw ConfigError("disk.data.prefetch_trajectories", "must be >= 1");
  if (!(c.disk.prior_noise_std >= 0))
    throw ConfigError("disk.prior_noise_std", "must be >= 0 (pixels per axis; 0 = off)");
  if (dd.heatmap_radius <= 0 || dd.soft_heatmap_edge <= 0)
    throw ConfigError("disk.data.heatmap_radius", "must be > 0");
  if (dd.position_scale <= 0) throw ConfigError("disk.data.position_scale", "must be > 0");
  if (dd.image_mean.size() != 3 || dd.image_std.size() != 3) {
    throw ConfigError("disk.data.image_mean", "image_mean and image_std need 3 values (R, G, B)");
  }
}

std::string to_yaml(const Config& config, bool with_docs) {
  YAML::Emitter out;
  out << YAML::BeginMap;
  YamlWriter writer(out, with_docs);
  const_cast<Config&>(config).visit(writer);  // the writer only reads
  out << YAML::EndMap;
  return std::string(out.c_str()) + "\n";
}

}  // namespace dnd
