// The one strict YAML reader every file of the project goes through (configs, table presets, manifests):
// a single document whose top level is a map, no key twice in any map. Errors (ConfigError, src/core/check.h)
// name the file, and the line and column of a syntax error.
#pragma once

#include <yaml-cpp/yaml.h>

#include <string>

namespace dnd {

// Reads and parses `path` strictly (see above); an empty file is an empty map.
YAML::Node load_strict_yaml(const std::string& path);

}  // namespace dnd
