#include "src/core/checkpoint.h"

#include <fmt/format.h>
#include <torch/serialize.h>
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <set>

#include "src/core/check.h"
#include "src/core/fused_updates.h"
#include "src/core/torch_archive.h"

namespace dnd {
namespace {

namespace fs = std::filesystem;

constexpr uintmax_t kMaxFileBytes = uintmax_t{1} << 36;  // 64 GiB: a bound on what one load may allocate

std::vector<char> read_bytes(const std::string& path, const char* what) {
  std::error_code error;
  const auto status = fs::status(path, error);
  DND_CHECK(fs::exists(status), "cannot open ", what, " '", path, "': no such file (does the run folder exist?)");
  DND_CHECK(fs::is_regular_file(status), what, " '", path, "' is not a regular file (a folder, device or pipe); ",
            "give the path of a .pt file");
  const auto size = fs::file_size(path, error);
  DND_CHECK(!error && size <= kMaxFileBytes, what, " '", path, "' is ", size,
            " bytes, more than the 64 GiB a checkpoint may have");
  std::ifstream in(path, std::ios::binary);
  DND_CHECK(in, "cannot open ", what, " '", path, "': check its permissions");
  std::vector<char> bytes(static_cast<size_t>(size));
  in.read(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  DND_CHECK(in.gcount() == static_cast<std::streamsize>(bytes.size()), "cannot read ", what, " '", path,
            "': it changed size while being read");
  return bytes;
}

// The file's root value. Nothing reaches LibTorch's unpickler before check_torch_archive accepted it.
c10::IValue unpickle(const std::string& path, const char* what, Checksum checksum) {
  const auto bytes = read_bytes(path, what);
  const TorchArchive archive = check_torch_archive(bytes, path, what);
  DND_CHECK(archive.has_checksum || checksum == Checksum::kOptional, what, " '", path,
            "' carries no dnd checksum (it was saved by torch.save or its zip comment was removed), so its bytes "
            "cannot be trusted to be the ones written; bring it in with `dnd import ", path,
            " OUT.pt`, which checks it and writes a checksummed copy");
  try {
    return torch::pickle_load(archive.rewritten.empty() ? bytes : archive.rewritten);
  } catch (const c10::Error& e) {
    const std::string msg = e.what_without_backtrace();
    throw Error(str_cat(what, " '", path, "' is truncated or corrupt (", msg.substr(0, msg.find('\n')),
                        "); use an earlier copy or save it again"));
  } catch (const std::exception& e) {  // e.g. std::out_of_range from a malformed pickle
    throw Error(str_cat(what, " '", path, "' is corrupt (", e.what(), "); use an earlier copy or save it again"));
  }
}

c10::Dict<std::string, at::Tensor> to_dict(const TensorMap& tensors) {
  c10::Dict<std::string, at::Tensor> dict;
  for (const auto& [k, v] : tensors) dict.insert(k, v.detach().cpu().contiguous());
  return dict;
}

// The entry '_metadata': {'_metadata': ...} that reading a state dict's OrderedDict leaves (torch_archive.h).
template <class Entry>
bool is_state_dict_metadata(const Entry& entry) {
  return entry.key().isString() && entry.key().toStringRef() == "_metadata" && entry.value().isGenericDict();
}

TensorMap from_generic_dict(const c10::impl::GenericDict& dict, const std::string& where) {
  TensorMap out;
  for (const auto& entry : dict) {
    if (is_state_dict_metadata(entry)) continue;
    DND_CHECK(entry.key().isString(), where, ": a key is not a string");
    const auto& key = entry.key().toStringRef();
    DND_CHECK(entry.value().isTensor(), where, ": entry '", key, "' is not a tensor");
    out[key] = entry.value().toTensor();
  }
  return out;
}

// Every tensor in `dict` and the dicts inside it, named by their keys joined with '.'; the names of other
// values go to `skipped`, and with `groups` the keys of `dict`'s entries that are dicts holding tensors.
void collect_tensors(const c10::impl::GenericDict& dict, const std::string& prefix, TensorMap& tensors,
                     std::vector<std::string>& skipped, std::vector<std::string>* groups = nullptr) {
  for (const auto& entry : dict) {
    if (is_state_dict_metadata(entry)) continue;
    const std::string key = prefix + (entry.key().isString() ? entry.key().toStringRef()
                                                             : std::to_string(entry.key().toInt()));
    if (entry.value().isTensor()) {
      tensors[key] = entry.value().toTensor();
    } else if (entry.value().isGenericDict()) {
      const size_t before = tensors.size();
      collect_tensors(entry.value().toGenericDict(), key + ".", tensors, skipped);
      if (groups && tensors.size() > before) groups->push_back(key);
    } else {
      skipped.push_back(key);
    }
  }
}

const c10::IValue& require(const c10::impl::GenericDict& dict, const std::string& key,
                           const std::string& path) {
  const auto it = dict.find(key);
  DND_CHECK(it != dict.end(), "checkpoint '", path, "' has no '", key,
            "' entry: it is not a complete dnd checkpoint");
  return it->value();
}

int64_t require_int(const c10::impl::GenericDict& dict, const std::string& key, const std::string& path,
                    int64_t lowest, int64_t highest) {
  const auto& v = require(dict, key, path);
  DND_CHECK(v.isInt(), "checkpoint '", path, "': '", key, "' is ", v.tagKind(), ", not an integer");
  const int64_t n = v.toInt();
  DND_CHECK(n >= lowest && n <= highest, "checkpoint '", path, "': '", key, "' is ", n, ", outside ", lowest, "..",
            highest);
  return n;
}

const std::string& require_string(const c10::impl::GenericDict& dict, const std::string& key,
                                  const std::string& path) {
  const auto& v = require(dict, key, path);
  DND_CHECK(v.isString(), "checkpoint '", path, "': '", key, "' is ", v.tagKind(), ", not a string");
  return v.toStringRef();
}

TensorMap require_tensors(const c10::impl::GenericDict& dict, const std::string& key, const std::string& path) {
  const auto& v = require(dict, key, path);
  DND_CHECK(v.isGenericDict(), "checkpoint '", path, "': '", key, "' is ", v.tagKind(), ", not a dict of tensors");
  return from_generic_dict(v.toGenericDict(), path + " [" + key + "]");
}

bool has_format_tag(const c10::impl::GenericDict& dict) {
  const auto format = dict.find("format");
  return format != dict.end() && format->value().isString() && format->value().toStringRef() == "dnd-checkpoint";
}

Checkpoint checkpoint_from_dict(const c10::impl::GenericDict& dict, const std::string& path) {
  Checkpoint c;
  c.format_version = require_int(dict, "format_version", path, 1, std::numeric_limits<int64_t>::max());
  DND_CHECK(c.format_version <= kCheckpointFormatVersion, "checkpoint '", path, "' has format version ",
            c.format_version, " but this build reads up to ", kCheckpointFormatVersion,
            ": update the program");
  c.config_yaml = require_string(dict, "config", path);
  c.step = require_int(dict, "step", path, 0, kMaxCheckpointStep);
  c.model = require_tensors(dict, "model", path);
  c.ema = require_tensors(dict, "ema", path);
  c.optimizer = require_tensors(dict, "optimizer", path);
  c.rng = require_tensors(dict, "rng", path);
  c.extra = require_tensors(dict, "extra", path);
  return c;
}

}  // namespace

void save_checkpoint(const Checkpoint& c, const std::string& path) {
  c10::impl::GenericDict root(c10::StringType::get(), c10::AnyType::get());
  root.insert("format", std::string("dnd-checkpoint"));
  root.insert("format_version", c.format_version);
  root.insert("config", c.config_yaml);
  root.insert("step", c.step);
  root.insert("model", to_dict(c.model));
  root.insert("ema", to_dict(c.ema));
  root.insert("optimizer", to_dict(c.optimizer));
  root.insert("rng", to_dict(c.rng));
  root.insert("extra", to_dict(c.extra));
  const std::vector<char> bytes = with_checksum(torch::pickle_save(c10::IValue(root)));
  write_file_atomically(
      path, [&](std::ostream& out) { out.write(bytes.data(), static_cast<std::streamsize>(bytes.size())); });
}

Checkpoint load_checkpoint(const std::string& path, Checksum checksum) {
  const c10::IValue value = unpickle(path, "checkpoint", checksum);
  DND_CHECK(value.isGenericDict(), "checkpoint '", path,
            "' does not hold a dict: it is not a dnd checkpoint");
  const auto dict = value.toGenericDict();
  DND_CHECK(has_format_tag(dict), "'", path,
            "' is not a dnd checkpoint (no format tag); a plain state dict is imported with `dnd import FILE OUT.pt "
            "--config CONFIG`");
  return checkpoint_from_dict(dict, path);
}

ForeignFile load_foreign_file(const std::string& path) {
  const c10::IValue value = unpickle(path, "file", Checksum::kOptional);
  DND_CHECK(value.isGenericDict(), "'", path, "' does not hold a dict; in Python save a state dict with "
            "torch.save(model.state_dict(), path)");
  const auto dict = value.toGenericDict();
  ForeignFile file;
  file.is_checkpoint = has_format_tag(dict);
  if (file.is_checkpoint) {
    file.checkpoint = checkpoint_from_dict(dict, path);
    return file;
  }
  collect_tensors(dict, "", file.tensors, file.skipped, &file.groups);
  return file;
}

TensorMap state_dict(const torch::nn::Module& module) {
  TensorMap out;
  for (const auto& p : module.named_parameters(/*recurse=*/true)) out[p.key()] = p.value().detach();
  for (const auto& b : module.named_buffers(/*recurse=*/true)) out[b.key()] = b.value().detach();
  return out;
}

void load_state_dict(torch::nn::Module& module, const TensorMap& weights, const std::string& source) {
  const TensorMap targets = state_dict(module);
  std::vector<std::string> missing, unexpected, mismatched;
  for (const auto& [name, t] : targets) {
    const auto it = weights.find(name);
    if (it == weights.end()) {
      missing.push_back(name);
    } else if (it->second.sizes() != t.sizes()) {
      mismatched.push_back(str_cat(name, " (file ", it->second.sizes(), ", model ", t.sizes(), ")"));
    }
  }
  for (const auto& kv : weights) {
    if (!targets.count(kv.first)) unexpected.push_back(kv.first);
  }
  if (!missing.empty() || !unexpected.empty() || !mismatched.empty()) {
    std::string msg = str_cat(source, ": weights do not fit the model (the config that built it differs?)");
    if (!missing.empty()) msg += str_cat("; missing ", missing.size(), ": ", list_names(missing));
    if (!unexpected.empty()) msg += str_cat("; unexpected ", unexpected.size(), ": ", list_names(unexpected));
    if (!mismatched.empty()) msg += str_cat("; wrong shape: ", list_names(mismatched));
    throw Error(msg);
  }
  torch::NoGradGuard no_grad;
  for (const auto& [name, t] : targets) t.copy_(weights.at(name));
}

void load_checkpoint_weights(torch::nn::Module& module, const Checkpoint& checkpoint, bool use_raw,
                             const std::string& path) {
  const TensorMap& weights = use_raw ? checkpoint.model : checkpoint.ema;
  const std::string source = path + (use_raw ? " [model]" : " [ema]");
  for (const auto& [name, t] : weights) {
    if (t.is_floating_point()) {
      DND_CHECK(torch::isfinite(t).all().item<bool>(), source, ": weight '", name,
                "' holds NaN or infinite values; the run diverged before this checkpoint was written (use an "
                "earlier checkpoint or train again with a lower optim.lr)");
    }
  }
  load_state_dict(module, weights, source);
}

TensorMap load_tensor_file(const std::string& path, Checksum checksum) {
  const c10::IValue value = unpickle(path, "tensor file", checksum);
  DND_CHECK(
      value.isGenericDict(), "tensor file '", path,
      "' does not hold a dict; in Python save it with torch.save(model.state_dict(), path)");
  return from_generic_dict(value.toGenericDict(), path);
}

void save_tensor_file(const TensorMap& tensors, const std::string& path) {
  const std::vector<char> bytes = with_checksum(torch::pickle_save(c10::IValue(to_dict(tensors))));
  write_file_atomically(
      path, [&](std::ostream& out) { out.write(bytes.data(), static_cast<std::streamsize>(bytes.size())); });
}

TensorMap select_prefix(const TensorMap& tensors, const std::string& prefix) {
  TensorMap out;
  for (const auto& [k, v] : tensors) {
    if (k.compare(0, prefix.size(), prefix) == 0) out[k.substr(prefix.size())] = v;
  }
  return out;
}

TensorMap adamw_state(const torch::optim::AdamW& optimizer, const torch::nn::Module& module) {
  TensorMap out;
  for (const auto& p : module.named_parameters(true)) {
    const auto it = optimizer.state().find(adamw_state_key(p.value()));
    if (it == optimizer.state().end()) continue;  // never stepped (e.g. an unused parameter)
    const auto& s = static_cast<const torch::optim::AdamWParamState&>(*it->second);
    out[p.key() + "/step"] = torch::tensor(s.step(), torch::kInt64);
    out[p.key() + "/exp_avg"] = s.exp_avg().detach();
    out[p.key() + "/exp_avg_sq"] = s.exp_avg_sq().detach();
    if (s.max_exp_avg_sq().defined()) out[p.key() + "/max_exp_avg_sq"] = s.max_exp_avg_sq().detach();
  }
  return out;
}

void load_adamw_state(torch::optim::AdamW& optimizer, const torch::nn::Module& module, const TensorMap& state,
                      const std::string& source) {
  std::set<std::string> used;
  optimizer.state().clear();
  for (const auto& p : module.named_parameters(true)) {
    const auto step = state.find(p.key() + "/step");
    if (step == state.end()) continue;
    DND_CHECK(step->second.numel() == 1 && !step->second.is_complex(), source, ": optimizer step of '", p.key(),
              "' is a tensor of shape ", step->second.sizes(), ", not one number");
    const double steps = step->second.item<double>();
    DND_CHECK(steps >= 0 && steps <= static_cast<double>(kMaxCheckpointStep), source, ": optimizer step of '",
              p.key(), "' is ", steps, ", outside 0..", kMaxCheckpointStep);
    auto s = std::make_unique<torch::optim::AdamWParamState>();
    s->step(static_cast<int64_t>(steps));
    for (const char* part : {"exp_avg", "exp_avg_sq"}) {
      const auto it = state.find(p.key() + "/" + part);
      DND_CHECK(it != state.end(), source, ": optimizer state of '", p.key(), "' lacks ", part);
      DND_CHECK(it->second.sizes() == p.value().sizes() && it->second.is_floating_point(), source, ": optimizer ",
                part, " of '", p.key(), "' is ", it->second.dtype(), " of shape ", it->second.sizes(),
                "; the parameter is ", p.value().dtype(), " of shape ", p.value().sizes());
      auto t = it->second.to(p.value().options()).clone();
      if (std::string(part) == "exp_avg")
        s->exp_avg(t);
      else
        s->exp_avg_sq(t);
      used.insert(it->first);
    }
    const auto max_sq = state.find(p.key() + "/max_exp_avg_sq");
    if (max_sq != state.end()) {
      DND_CHECK(max_sq->second.sizes() == p.value().sizes(), source, ": optimizer max_exp_avg_sq of '", p.key(),
                "' has shape ", max_sq->second.sizes(), ", the parameter ", p.value().sizes());
      s->max_exp_avg_sq(max_sq->second.to(p.value().options()).clone());
      used.insert(max_sq->first);
    }
    used.insert(step->first);
    optimizer.state()[adamw_state_key(p.value())] = std::move(s);
  }
  std::vector<std::string> unexpected;
  for (const auto& kv : state) {
    if (!used.count(kv.first)) unexpected.push_back(kv.first);
  }
  DND_CHECK(unexpected.empty(), source,
            ": optimizer state for parameters the model lacks: ", list_names(unexpected));
}

}  // namespace dnd
