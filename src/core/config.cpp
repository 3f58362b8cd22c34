#include "src/core/config.h"
#include "src/core/strict_yaml.h"

#include <fmt/format.h>
#include <yaml-cpp/eventhandler.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <utility>
#include <vector>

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

  template <class E>
  void choice(const char* key, E& value, const char* /*doc*/) {
    known_.push_back(key);
    const YAML::Node child = node_[key];
    if (!child) return;
    std::string name;
    read_value(child, join_path(prefix_, key), name);
    const auto parsed = choice_from_name<E>(name);
    if (!parsed) throw ConfigError(join_path(prefix_, key), str_cat("'", name, "' is not one of: ", choice_names<E>()));
    value = *parsed;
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
  template <class E>
  void choice(const char* key, const E& value, const char* doc) {
    const std::string d = str_cat(doc, " (", choice_names<E>(" | "), ")");
    field(key, std::string(name_of(value)), d.c_str());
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

// Map keys are plain names, each once per map (YAML would let a second one silently win).
void reject_duplicate_keys(const YAML::Node& node, const std::string& origin, const std::string& path) {
  if (node.IsSequence()) {
    for (const auto& item : node) reject_duplicate_keys(item, origin, path);
    return;
  }
  if (!node.IsMap()) return;
  std::set<std::string> seen;
  for (const auto& kv : node) {
    if (!kv.first.IsScalar()) {
      throw ConfigError(path, "a key is a " + describe(kv.first) + "; keys are names such as train or steps",
                        origin);
    }
    const std::string key = kv.first.Scalar();
    if (!seen.insert(key).second) {
      throw ConfigError(join_path(path, key), "the key appears twice in one map; keep one of them", origin);
    }
    reject_duplicate_keys(kv.second, origin, join_path(path, key));
  }
}

// YAML is text: control characters other than tab, CR and LF are refused before yaml-cpp sees them.
void refuse_control_characters(const std::string& text, const std::string& origin) {
  for (size_t k = 0; k < text.size(); ++k) {
    const auto c = static_cast<unsigned char>(text[k]);
    if ((c < 0x20 && c != '\t' && c != '\n' && c != '\r') || c == 0x7f) {
      const size_t line_start = text.rfind('\n', k) == std::string::npos ? 0 : text.rfind('\n', k) + 1;
      const auto line = std::count(text.begin(), text.begin() + static_cast<std::ptrdiff_t>(k), '\n') + 1;
      throw ConfigError("", fmt::format("YAML syntax error: control character 0x{:02x}; a YAML file is text", c),
                        str_cat(origin, ":", line, ":", k - line_start + 1));
    }
  }
}

// The most values a document may hold with its aliases expanded (a "billion laughs" file, whose aliases of
// aliases stand for 10^9 values in a few lines, is refused before any walk over its tree).
constexpr uint64_t kMaxExpandedYamlValues = uint64_t{1} << 20;

// A pass over one document's parser events that records where it starts and counts its values with every
// alias counted at the size of the node it names.
class DocumentShape : public YAML::EventHandler {
 public:
  YAML::Mark start;
  uint64_t expanded_values = 0;

  void OnDocumentStart(const YAML::Mark& mark) override { start = mark; }
  void OnDocumentEnd() override {}
  void OnNull(const YAML::Mark&, YAML::anchor_t anchor) override { leaf(anchor); }
  void OnScalar(const YAML::Mark&, const std::string&, YAML::anchor_t anchor, const std::string&) override {
    leaf(anchor);
  }
  void OnAlias(const YAML::Mark&, YAML::anchor_t anchor) override {
    expanded_values += anchor < sizes_.size() ? sizes_[anchor] : 1;
  }
  void OnSequenceStart(const YAML::Mark&, const std::string&, YAML::anchor_t anchor,
                       YAML::EmitterStyle::value) override {
    open_.push_back({anchor, expanded_values++});
  }
  void OnMapStart(const YAML::Mark&, const std::string&, YAML::anchor_t anchor, YAML::EmitterStyle::value) override {
    open_.push_back({anchor, expanded_values++});
  }
  void OnSequenceEnd() override { close(); }
  void OnMapEnd() override { close(); }

 private:
  void leaf(YAML::anchor_t anchor) {
    ++expanded_values;
    remember(anchor, 1);
  }
  void close() {
    remember(open_.back().first, expanded_values - open_.back().second);
    open_.pop_back();
  }
  void remember(YAML::anchor_t anchor, uint64_t size) {
    if (anchor == YAML::NullAnchor) return;
    if (sizes_.size() <= anchor) sizes_.resize(anchor + 1, 1);
    sizes_[anchor] = size;
  }
  std::vector<uint64_t> sizes_;                                // anchor id -> values of the node it names
  std::vector<std::pair<YAML::anchor_t, uint64_t>> open_;  // open collections: anchor, count at their start
};

// Parses one YAML document. yaml-cpp's LoadAll never returns on text where the first document cannot go on
// (a ',' outside [...], text after a quoted value on its line: each further call reads one more empty
// document there), so the parser is asked for two documents at most, and a second one is refused with its
// position. Syntax errors name the line and column.
YAML::Node parse_one_document(const std::string& text, const std::string& origin) {
  refuse_control_characters(text, origin);
  try {
    std::istringstream in(text);
    YAML::Parser parser(in);
    DocumentShape first, second;
    if (!parser.HandleNextDocument(first)) return YAML::Node();
    if (parser.HandleNextDocument(second)) {
      throw ConfigError("",
                        "YAML syntax error: the text goes on after the document ends (a second document after "
                        "'---', or text that cannot continue it, such as a ',' outside [...] or a value after a "
                        "quoted one on its line); a config is one document",
                        str_cat(origin, ":", second.start.line + 1, ":", second.start.column + 1));
    }
    if (first.expanded_values > kMaxExpandedYamlValues) {
      throw ConfigError("", str_cat("its aliases (*name) expand to ", first.expanded_values, " values, more than ",
                                    kMaxExpandedYamlValues, "; write the values out or use fewer aliases"),
                        origin);
    }
    return YAML::Load(text);
  } catch (const YAML::ParserException& e) {
    throw ConfigError("", str_cat("YAML syntax error: ", e.msg),
                      str_cat(origin, ":", e.mark.line + 1, ":", e.mark.column + 1));
  } catch (const YAML::Exception& e) {
    throw ConfigError("", str_cat("YAML error: ", e.what()), origin);
  }
}

YAML::Node parse_yaml_text(const std::string& text, const std::string& origin) {
  const YAML::Node node = parse_one_document(text, origin);
  if (node.IsNull()) return YAML::Node(YAML::NodeType::Map);
  if (!node.IsMap()) throw ConfigError("", "the top level must be a map of settings", origin);
  reject_duplicate_keys(node, origin, "");
  return node;
}

std::string read_text_file(const fs::path& path) {
  std::error_code error;
  if (fs::exists(path, error) && !fs::is_regular_file(path, error)) {
    throw ConfigError("", "the config is not a file (a folder?): name a .yaml file", path.string());
  }
  std::ifstream in(path);
  if (!in) throw ConfigError("", "cannot open the config file: check the path", path.string());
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
    value = parse_one_document(assignment.substr(eq + 1), "the value of the override");
  } catch (const ConfigError& e) {
    throw ConfigError(path, str_cat("override value is not valid YAML: ", e.what()));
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
  try {
    std::vector<std::string> chain;
    YAML::Node tree = resolve_extends(parse_yaml_text(yaml_text, origin), base_dir, origin, chain);
    return parse_tree(tree, overrides);
  } catch (const ConfigError& e) {
    throw e.in(origin);
  } catch (const YAML::Exception& e) {
    throw ConfigError("", str_cat("YAML error: ", e.what()), origin);
  }
}

Config load_config(const std::string& path, const std::vector<std::string>& overrides) {
  const fs::path p = fs::weakly_canonical(fs::path(path));
  try {
    std::vector<std::string> chain{p.string()};
    YAML::Node tree = parse_yaml_text(read_text_file(p), p.string());
    tree = resolve_extends(tree, p.parent_path(), p.string(), chain);
    return parse_tree(tree, overrides);
  } catch (const ConfigError& e) {
    throw e.in(p.string());
  } catch (const YAML::Exception& e) {
    throw ConfigError("", str_cat("YAML error: ", e.what()), p.string());
  } catch (const Error& e) {
    throw ConfigError("", e.what(), p.string());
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

void require_task(const Config& config, Task task, const std::string& what) {
  if (config.task != task) throw Error(str_cat(what, " is a checkpoint of task '", config.task, "', not ", task));
}

YAML::Node load_strict_yaml(const std::string& path) { return parse_yaml_text(read_text_file(path), path); }

}  // namespace dnd
