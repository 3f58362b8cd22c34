#include "experiments/table_preset.h"

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <set>

#include "experiments/tasks.h"
#include "src/core/check.h"
#include "src/core/slug.h"
#include "src/core/strict_yaml.h"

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

// The preset's YAML with `extends: FILE` resolved (see table_preset.h); `chain` holds the presets that extend
// it, to refuse a cycle.
YAML::Node resolve_table_extends(const std::string& path, std::vector<std::string> chain) {
  const YAML::Node root = load_strict_yaml(path);  // one document, no key twice
  const auto parent_name = root["extends"];
  if (!parent_name) {
    DND_CHECK(!root["configs"], path, ": 'configs:' renames the run configs of the preset named by 'extends:', "
              "which this preset lacks");
    return root;
  }
  DND_CHECK(parent_name.IsScalar() && parent_name.as<std::string>().find('/') == std::string::npos, path,
            ": extends must name a table preset in the same folder (its runs' configs are relative to it)");
  const auto parent_path = (fs::path(path).parent_path() / parent_name.as<std::string>()).string();
  DND_CHECK(fs::is_regular_file(parent_path), path, ": extends names '", parent_path, "', which is not a file");
  chain.push_back(fs::weakly_canonical(path).string());
  DND_CHECK(std::find(chain.begin(), chain.end(), fs::weakly_canonical(parent_path).string()) == chain.end(), path,
            ": extends cycle through '", parent_path, "'");
  const YAML::Node parent = resolve_table_extends(parent_path, chain);
  DND_CHECK(parent["table"] && parent["table"].IsMap(), path, ": extends names '", parent_path,
            "', which is not a table preset (it has no 'table:' map)");
  YAML::Node out;
  YAML::Node table = YAML::Clone(parent["table"]);
  if (const auto own = root["table"]) {
    DND_CHECK(own.IsMap(), path, ": table must be a map of the keys that replace the parent's");
    for (const auto& key : own) table[key.first.as<std::string>()] = key.second;
  }
  out["table"] = table;
  const auto configs = root["configs"];
  DND_CHECK(!configs || configs.IsMap(), path, ": configs must be a map {PARENT_CONFIG: CONFIG, ...}");
  std::set<std::string> renamed;
  YAML::Node runs;
  if (const auto parent_runs = parent["runs"]) {
    for (const auto& item : parent_runs) {
      YAML::Node run = YAML::Clone(item.second);
      const auto config = item.second.IsMap() ? item.second["config"] : YAML::Node();
      if (configs && config && config.IsScalar() && configs[config.as<std::string>()]) {
        renamed.insert(config.as<std::string>());
        run["config"] = configs[config.as<std::string>()].as<std::string>();
      }
      runs[item.first.as<std::string>()] = run;
    }
  }
  if (configs) {
    for (const auto& key : configs) {
      DND_CHECK(renamed.count(key.first.as<std::string>()) == 1, path, ": configs renames '",
                key.first.as<std::string>(), "', which no run of ", parent_path, " uses");
    }
  }
  if (const auto own_runs = root["runs"]) {
    DND_CHECK(own_runs.IsMap(), path, ": runs must be a map of NAME: {config: FILE, ...}");
    for (const auto& item : own_runs) runs[item.first.as<std::string>()] = item.second;
  }
  out["runs"] = runs;
  for (const char* key : {"rows", "claims"}) {
    if (root[key] || parent[key]) out[key] = root[key] ? root[key] : parent[key];
  }
  for (const auto& key : root) {
    const auto k = key.first.as<std::string>();
    DND_CHECK(k == "extends" || k == "configs" || k == "table" || k == "runs" || k == "rows" || k == "claims", path,
              ": unknown top-level key '", k, "' (known: extends, configs, table, runs, rows, claims)");
  }
  return out;
}

}  // namespace

std::string TableClaim::text() const { return better + (strict ? " < " : " <= ") + worse; }

std::vector<int64_t> TablePreset::run_seeds() const { return seeds.empty() ? std::vector<int64_t>{-1} : seeds; }

const TableRun& TablePreset::run(const std::string& name) const {
  for (const auto& r : runs) {
    if (r.name == name) return r;
  }
  throw Error(path + ": no run named '" + name + "' under runs:");
}

double TablePreset::run_grid_fraction(const std::string& name) const {
  const double own = run(name).grid_fraction;
  return own > 0 ? own : grid_fraction;
}

const std::vector<std::string>& table_reference_row_names(Task task) {
  static const std::vector<std::string> kitti{"Dead reckoning (process model alone)"};
  static const std::vector<std::string> disk{"Process model (dead reckoning)", "Truth where visible"};
  return task == Task::kKitti ? kitti : disk;
}

bool is_table_preset(const std::string& path) {
  if (!fs::is_regular_file(path)) return false;
  try {
    return static_cast<bool>(resolve_table_extends(path, {})["table"]);
  } catch (const Error&) {
    return false;
  } catch (const YAML::Exception&) {
    return false;
  }
}

TablePreset load_table_preset(const std::string& path) {
  DND_CHECK(fs::is_regular_file(path), "table preset '", path, "' is not a file (see configs/disk/table_*.yaml)");
  TablePreset p;
  p.path = path;
  const fs::path base = fs::path(path).parent_path();
  try {
    const YAML::Node root = resolve_table_extends(path, {});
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
    if (table["seeds"]) {
      DND_CHECK(table["seeds"].IsSequence() && table["seeds"].size() > 0, path,
                ": table.seeds must be a non-empty list of seeds, e.g. [0, 1, 2]");
      for (const auto& s : table["seeds"]) {
        const auto seed = s.as<int64_t>();
        DND_CHECK(seed >= 0, path, ": table.seeds holds ", seed, "; seeds are >= 0");
        DND_CHECK(std::find(p.seeds.begin(), p.seeds.end(), seed) == p.seeds.end(), path, ": table.seeds lists ",
                  seed, " twice");
        p.seeds.push_back(seed);
      }
    }
    if (table["grid_points"]) p.grid_points = table["grid_points"].as<int64_t>();
    if (table["grid_fraction"]) p.grid_fraction = table["grid_fraction"].as<double>();
    if (table["belief_samples"]) p.belief_samples = table["belief_samples"].as<int64_t>();
    DND_CHECK(p.belief_samples == 0 || (p.belief_samples >= 2 && p.belief_samples <= 4096), path,
              ": table.belief_samples must be 0 (no belief scored) or 2..4096");
    DND_CHECK(p.grid_points >= 0, path, ": table.grid_points must be >= 0 (0: no grids)");
    DND_CHECK(p.grid_fraction > 0 && p.grid_fraction <= 1, path, ": table.grid_fraction must be in (0, 1], not ",
              p.grid_fraction);
    for (const auto& key : table) {
      const auto k = key.first.as<std::string>();
      DND_CHECK(k == "name" || k == "run_dir" || k == "data" || k == "set" || k == "eval_trajectories" ||
                    k == "parallel" || k == "folds" || k == "seeds" || k == "grid_points" || k == "grid_fraction" ||
                    k == "belief_samples",
                path, ": unknown key table.", k,
                " (known: name, run_dir, data, set, eval_trajectories, parallel, folds, seeds, grid_points, "
                "grid_fraction, belief_samples)");
    }
    const auto data = load_config(p.data_config);
    p.task = data.task;
    const auto& task = task_spec(p.task);
    DND_CHECK(task.run_table, path, ": table.data is a config of task ", p.task, ", which has no table");
    if (task.fold_count) {
      const int64_t count = task.fold_count(data);
      if (table["folds"]) {
        DND_CHECK(table["folds"].IsSequence(), path, ": table.folds must be a list of fold indices");
        for (const auto& f : table["folds"]) {
          const auto fold = f.as<int64_t>();
          DND_CHECK(std::find(p.folds.begin(), p.folds.end(), fold) == p.folds.end(), path, ": table.folds lists ",
                    fold, " twice");
          p.folds.push_back(fold);
        }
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
      DND_CHECK(item.second.IsMap(), where, " must be a map {config, after, set, grid}");
      for (const auto& key : item.second) {
        const auto k = key.first.as<std::string>();
        DND_CHECK(k == "config" || k == "after" || k == "set" || k == "grid" || k == "grid_fraction", where,
                  ": unknown key '", k, "' (known: config, after, set, grid, grid_fraction)");
      }
      r.config_path = (base / required_string(item.second, "config", where)).string();
      if (item.second["after"]) r.after = item.second["after"].as<std::string>();
      r.overrides = string_list(item.second["set"], where + ".set");
      if (const auto grid = item.second["grid"]) {
        DND_CHECK(grid.IsSequence(), where, ".grid must be a list of points, each a list of key=value strings");
        for (size_t g = 0; g < grid.size(); ++g)
          r.grid.push_back(string_list(grid[g], where + ".grid[" + std::to_string(g) + "]"));
      }
      if (item.second["grid_fraction"]) {
        r.grid_fraction = item.second["grid_fraction"].as<double>();
        DND_CHECK(r.grid_fraction > 0 && r.grid_fraction <= 1, where, ".grid_fraction must be in (0, 1], not ",
                  r.grid_fraction);
      }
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
      // Each row's evaluations go to rows/<slug of its name>: two names with one slug would share a folder.
      for (const auto& other : p.rows) {
        DND_CHECK(slug(other.name) != slug(row.name), where, ": its folder rows/", slug(row.name),
                  " is also row '", other.name, "''s; rename one of them");
      }
      p.rows.push_back(std::move(row));
    }
    if (const auto claims = root["claims"]) {
      DND_CHECK(claims.IsSequence(), path, ": claims must be a list of \"ROW A < ROW B\" strings");
      for (const auto& item : claims) {
        const auto text = item.as<std::string>();
        TableClaim claim;
        auto at = text.find(" <= ");
        size_t width = 4;
        if (at == std::string::npos) {
          at = text.find(" < ");
          width = 3;
        }
        DND_CHECK(at != std::string::npos, path, ": claim '", text, "' is not \"ROW A < ROW B\" or \"ROW A <= ROW B\"");
        claim.strict = width == 3;
        claim.better = text.substr(0, at);
        claim.worse = text.substr(at + width);
        const auto& references = table_reference_row_names(p.task);
        for (const auto& name : {claim.better, claim.worse}) {
          DND_CHECK(std::any_of(p.rows.begin(), p.rows.end(), [&](const TableRowSpec& r) { return r.name == name; }) ||
                        std::find(references.begin(), references.end(), name) != references.end(),
                    path, ": claim '", text, "' names '", name, "', which is no row (the rows of `rows:` and ",
                    fmt::format("{}", fmt::join(references, ", ")), ")");
        }
        p.claims.push_back(claim);
      }
    }
    for (const auto& key : root) {
      const auto k = key.first.as<std::string>();
      DND_CHECK(k == "table" || k == "runs" || k == "rows" || k == "claims", path, ": unknown top-level key '", k,
                "' (known: table, runs, rows, claims)");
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
  // The same search budget for every run that trains: table.grid_points points each.
  for (const auto& r : p.runs) {
    const auto where = path + " runs." + r.name;
    const auto config = table_run_base_config(p, r, -1, p.folds.front());
    if (p.grid_points == 0) {
      DND_CHECK(r.grid.empty(), where, " has a grid but table.grid_points is 0; set table.grid_points to the number "
                "of points every run searches");
    } else if (config.train.steps > 0 || !r.grid.empty()) {
      DND_CHECK(static_cast<int64_t>(r.grid.size()) == p.grid_points, where, ".grid has ", r.grid.size(),
                " point(s); table.grid_points asks every run that trains for ", p.grid_points,
                " (the same search budget for every row)");
    }
    for (size_t g = 0; g < r.grid.size(); ++g) table_run_base_config(p, r, static_cast<int64_t>(g), p.folds.front());
  }
  // Every row names a run, and its evaluation settings and its filter fit that run's config (on the first
  // fold), so that a wrong row is refused before anything trains.
  const auto& task = task_spec(p.task);
  for (const auto& row : p.rows) {
    const auto& run = p.run(row.run);
    const auto config = table_run_base_config(p, run, run.grid.empty() ? -1 : 0, p.folds.front());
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

std::vector<std::string> table_run_overrides(const TablePreset& preset, const TableRun& run, int64_t grid_point,
                                             int64_t fold) {
  auto overrides = preset.overrides;
  overrides.insert(overrides.end(), run.overrides.begin(), run.overrides.end());
  if (grid_point >= 0) {
    DND_CHECK(grid_point < static_cast<int64_t>(run.grid.size()), preset.path, ": runs.", run.name,
              " has no grid point ", grid_point);
    const auto& point = run.grid[static_cast<size_t>(grid_point)];
    overrides.insert(overrides.end(), point.begin(), point.end());
  }
  if (fold >= 0) overrides.push_back("kitti.data.fold=" + std::to_string(fold));
  return overrides;
}

Config table_run_config_with(const TablePreset& preset, const TableRun& run, std::vector<std::string> overrides) {
  const auto config = load_config(run.config_path, overrides);
  DND_CHECK(config.task == preset.task, preset.path, ": runs.", run.name, " is of task ", config.task, ", not ",
            preset.task, " as table.data");
  return config;
}

Config table_run_base_config(const TablePreset& preset, const TableRun& run, int64_t grid_point, int64_t fold) {
  auto overrides = table_run_overrides(preset, run, grid_point, fold);
  // Where the run it starts from trains (its jobs' checkpoints are resolved in experiments/table_runs.h).
  if (!run.after.empty()) overrides.push_back("train.init_from=" + (fs::path(preset.run_dir) / "runs" / run.after).string());
  return table_run_config_with(preset, run, overrides);
}

}  // namespace dnd::experiments
