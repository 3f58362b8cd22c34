#include "experiments/table_preset.h"

#include <yaml-cpp/yaml.h>

#include <set>

#include "experiments/tasks.h"
#include "src/core/check.h"
#include "train/trainer.h"

namespace dnd::experiments {
namespace {

namespace fs = std::filesystem;

std::vector<std::string> string_list(const YAML::Node& node, const std::string& where) {
  if (!node) return {};
  DND_CHECK(node.IsSequence(), where, " must be a list of key=value strings");
  std::vector<std::string> out;
  for (const auto& item : node) out.push_back(item.as<std::string>());
  return out;
}

std::string required_string(const YAML::Node& node, const std::string& key, const std::string& where) {
  DND_CHECK(node[key] && node[key].IsScalar(), where, ": '", key, "' is missing (a string)");
  return node[key].as<std::string>();
}

}  // namespace

fs::path table_run_folder(const TablePreset& preset, const std::string& run, int64_t fold) {
  const auto folder = fs::path(preset.run_dir) / "runs" / run;
  return fold < 0 ? folder : folder / ("fold_" + std::to_string(fold));
}

const TableRun& TablePreset::run(const std::string& name) const {
  for (const auto& r : runs) {
    if (r.name == name) return r;
  }
  throw Error(path + ": no run named '" + name + "' under runs:");
}

bool is_table_preset(const std::string& path) {
  if (!fs::is_regular_file(path)) return false;
  try {
    const auto root = YAML::LoadFile(path);
    return root.IsMap() && root["table"];
  } catch (const YAML::Exception&) {
    return false;
  }
}

TablePreset load_table_preset(const std::string& path) {
  DND_CHECK(fs::is_regular_file(path), "table preset '", path, "' is not a file (see configs/disk/table_*.yaml)");
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::Exception& e) {
    throw Error(path + ": " + e.what());
  }
  TablePreset p;
  p.path = path;
  const fs::path base = fs::path(path).parent_path();
  try {
    const auto table = root["table"];
    DND_CHECK(table && table.IsMap(), path, ": needs a 'table:' map (name, run_dir)");
    p.name = required_string(table, "name", path + " table");
    p.run_dir = required_string(table, "run_dir", path + " table");
    p.data_config = (base / required_string(table, "data", path + " table")).string();
    p.overrides = string_list(table["set"], path + " table.set");
    if (table["eval_trajectories"]) p.eval_trajectories = table["eval_trajectories"].as<int64_t>();
    if (table["parallel"]) p.parallel = table["parallel"].as<int64_t>();
    DND_CHECK(p.eval_trajectories >= 0 && p.parallel >= 1, path,
              ": table.eval_trajectories must be >= 0 and table.parallel >= 1");
    for (const auto& key : table) {
      const auto k = key.first.as<std::string>();
      DND_CHECK(k == "name" || k == "run_dir" || k == "data" || k == "set" || k == "eval_trajectories" ||
                    k == "parallel" || k == "folds",
                path, ": unknown key table.", k, " (known: name, run_dir, data, set, eval_trajectories, parallel, folds)");
    }
    const auto data = load_config(p.data_config);
    p.task = data.task;
    const auto& task = task_spec(p.task);
    DND_CHECK(task.run_table, path, ": table.data is a config of task ", p.task, ", which has no table");
    if (task.fold_count) {
      const int64_t count = task.fold_count(data);
      if (table["folds"]) {
        DND_CHECK(table["folds"].IsSequence(), path, ": table.folds must be a list of fold indices");
        for (const auto& f : table["folds"]) p.folds.push_back(f.as<int64_t>());
      } else {
        for (int64_t f = 0; f < count; ++f) p.folds.push_back(f);
      }
      DND_CHECK(!p.folds.empty(), path, ": table.folds is empty");
      for (const int64_t f : p.folds)
        DND_CHECK(0 <= f && f < count, path, ": table.folds holds ", f, ", outside 0..", count - 1);
    } else {
      DND_CHECK(!table["folds"], path, ": table.folds is for tables of a task with folds (kitti)");
      p.folds = {-1};
    }
    const auto runs = root["runs"];
    DND_CHECK(runs && runs.IsMap(), path, ": needs a 'runs:' map of NAME: {config: FILE, ...}");
    for (const auto& item : runs) {
      TableRun r;
      r.name = item.first.as<std::string>();
      const auto where = path + " runs." + r.name;
      DND_CHECK(item.second.IsMap(), where, " must be a map {config, after, set}");
      for (const auto& key : item.second) {
        const auto k = key.first.as<std::string>();
        DND_CHECK(k == "config" || k == "after" || k == "set", where, ": unknown key '", k,
                  "' (known: config, after, set)");
      }
      r.config_path = (base / required_string(item.second, "config", where)).string();
      if (item.second["after"]) r.after = item.second["after"].as<std::string>();
      r.overrides = string_list(item.second["set"], where + ".set");
      p.runs.push_back(std::move(r));
    }
    const auto rows = root["rows"];
    DND_CHECK(rows && rows.IsSequence(), path, ": needs a 'rows:' list of {name, run, set, paper}");
    for (const auto& item : rows) {
      TableRowSpec row;
      row.name = required_string(item, "name", path + " rows");
      const auto where = path + " row '" + row.name + "'";
      for (const auto& key : item) {
        const auto k = key.first.as<std::string>();
        DND_CHECK(k == "name" || k == "run" || k == "set" || k == "paper" || k == "paper_deg" || k == "filter", where,
                  ": unknown key '", k, "' (known: name, run, set, paper, paper_deg, filter)");
      }
      row.run = required_string(item, "run", where);
      if (item["paper"]) row.paper = item["paper"].as<std::string>();
      if (item["paper_deg"]) row.paper_deg = item["paper_deg"].as<std::string>();
      if (item["filter"]) row.filter = item["filter"].as<std::string>();
      row.eval_overrides = string_list(item["set"], where + ".set");
      p.rows.push_back(std::move(row));
    }
  } catch (const YAML::Exception& e) {
    throw Error(path + ": " + e.what());
  }
  for (const auto& r : p.runs) {
    std::set<std::string> chain{r.name};
    for (std::string a = r.after; !a.empty(); a = p.run(a).after) {
      DND_CHECK(chain.insert(a).second, path, ": runs.", r.name, " starts from itself through 'after'");
    }
  }
  // Every row names a run, and its evaluation settings and its filter fit that run's config (on the first
  // fold), so that a wrong row is refused before anything trains.
  const auto& task = task_spec(p.task);
  for (const auto& row : p.rows) {
    const auto config = table_run_config(p, p.run(row.run), p.folds.front());
    const auto where = path + " row '" + row.name + "'";
    const auto evaluated = parse_config(to_yaml(config), where + " set", row.eval_overrides);
    if (row.filter.empty()) continue;
    try {
      task.check_filter(row.filter, evaluated);
    } catch (const Error& e) {
      throw Error(where + ": " + e.what() + " (of runs." + row.run + ")");
    }
  }
  return p;
}

Config table_run_config(const TablePreset& preset, const TableRun& run, int64_t fold) {
  const bool folded = preset.folds.front() >= 0;
  DND_CHECK(folded == (fold >= 0), preset.path, ": runs.", run.name,
            folded ? " needs a fold (--fold K)" : " has no folds (disk)");
  auto overrides = preset.overrides;
  overrides.insert(overrides.end(), run.overrides.begin(), run.overrides.end());
  if (fold >= 0) overrides.push_back("kitti.data.fold=" + std::to_string(fold));
  overrides.push_back("train.run_dir=" + table_run_folder(preset, run.name, fold).string());
  if (!run.after.empty()) {
    overrides.push_back("train.init_from=" +
                        train::latest_checkpoint_path(table_run_folder(preset, run.after, fold).string()));
  }
  const auto config = load_config(run.config_path, overrides);
  DND_CHECK(config.task == preset.task, preset.path, ": runs.", run.name, " is of task ", config.task, ", not ",
            preset.task, " as table.data");
  return config;
}

}  // namespace dnd::experiments
