#include "src/core/checkpoint.h"

#include <fmt/format.h>
#include <torch/serialize.h>
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>

#include "src/core/check.h"
#include "src/core/fnv.h"

namespace dnd {
namespace {

namespace fs = std::filesystem;

// The files are zip archives (torch.save's format). Ours carry a checksum as the archive's comment: the tag
// and the FNV-1a 64 hash, in hex, of every byte before the comment-length field of the end record. Zip
// readers, torch.load included, ignore the comment.
constexpr char kChecksumTag[] = "dnd-fnv1a64:";
constexpr size_t kEndRecordBytes = 22;                     // end of central directory, without its comment
constexpr uintmax_t kMaxFileBytes = uintmax_t{1} << 36;  // 64 GiB: a bound on what one load may allocate

uint32_t little_endian(const std::vector<char>& bytes, size_t at, int width) {
  uint32_t v = 0;
  for (int i = width - 1; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(bytes[at + static_cast<size_t>(i)]);
  return v;
}

// The offset of the end-of-central-directory record whose comment runs exactly to the end of the file;
// npos when there is none (a truncated or foreign file).
size_t find_end_record(const std::vector<char>& bytes) {
  if (bytes.size() < kEndRecordBytes) return std::string::npos;
  const size_t lowest = bytes.size() >= kEndRecordBytes + 65535 ? bytes.size() - kEndRecordBytes - 65535 : 0;
  for (size_t at = bytes.size() - kEndRecordBytes + 1; at-- > lowest;) {
    if (bytes[at] == 'P' && bytes[at + 1] == 'K' && bytes[at + 2] == 5 && bytes[at + 3] == 6 &&
        at + kEndRecordBytes + little_endian(bytes, at + 20, 2) == bytes.size()) {
      return at;
    }
  }
  return std::string::npos;
}

std::string hex(uint64_t v) { return fmt::format("{:016x}", v); }

// Appends the checksum comment to a freshly written archive (whose end record has no comment).
std::vector<char> with_checksum(std::vector<char> bytes) {
  const size_t end = find_end_record(bytes);
  DND_CHECK(end != std::string::npos && end + kEndRecordBytes == bytes.size(),
            "internal: the serialised checkpoint is not a zip archive without a comment");
  const std::string comment = kChecksumTag + hex(fnv1a64(bytes.data(), end + 20));
  bytes[end + 20] = static_cast<char>(comment.size() & 0xff);
  bytes[end + 21] = static_cast<char>(comment.size() >> 8);
  bytes.insert(bytes.end(), comment.begin(), comment.end());
  return bytes;
}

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

// What a file must be before the unpickler sees it: a complete zip archive whose central directory lies
// inside the file and, where it carries our checksum, the bytes that were written.
void check_archive(const std::vector<char>& bytes, const std::string& path, const char* what) {
  DND_CHECK(!bytes.empty(), what, " '", path, "' is empty: it was probably cut off while being written");
  const std::string fix = "; use an earlier copy or save it again";
  DND_CHECK(bytes.size() >= 4 && bytes[0] == 'P' && bytes[1] == 'K' && bytes[2] == 3 && bytes[3] == 4, what, " '",
            path, "' is not a zip archive as torch.save and dnd write them (truncated or corrupt?)", fix);
  const size_t end = find_end_record(bytes);
  DND_CHECK(end != std::string::npos, what, " '", path, "' is truncated or corrupt (no end of its zip directory)",
            fix);
  const uint32_t directory_size = little_endian(bytes, end + 12, 4), directory_at = little_endian(bytes, end + 16, 4);
  if (directory_at != 0xffffffffu) {  // else the zip64 record holds them; the reader checks those
    DND_CHECK(uint64_t{directory_at} + directory_size <= end, what, " '", path,
              "' is truncated or corrupt (its zip directory points outside the file)", fix);
  }
  const std::string comment(bytes.begin() + static_cast<std::ptrdiff_t>(end + kEndRecordBytes), bytes.end());
  if (comment.rfind(kChecksumTag, 0) == 0) {
    const std::string expected = hex(fnv1a64(bytes.data(), end + 20));
    DND_CHECK(comment == kChecksumTag + expected, what, " '", path,
              "' does not match the checksum it was written with: its bytes changed since (bit rot, a partial "
              "copy or an edit)", fix);
  }
}

c10::IValue unpickle(const std::string& path, const char* what) {
  const auto bytes = read_bytes(path, what);
  check_archive(bytes, path, what);
  try {
    return torch::pickle_load(bytes);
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

TensorMap from_generic_dict(const c10::impl::GenericDict& dict, const std::string& where) {
  TensorMap out;
  for (const auto& entry : dict) {
    DND_CHECK(entry.key().isString(), where, ": a key is not a string");
    const auto& key = entry.key().toStringRef();
    DND_CHECK(entry.value().isTensor(), where, ": entry '", key, "' is not a tensor");
    out[key] = entry.value().toTensor();
  }
  return out;
}

const c10::IValue& require(const c10::impl::GenericDict& dict, const std::string& key,
                           const std::string& path) {
  const auto it = dict.find(key);
  DND_CHECK(it != dict.end(), "checkpoint '", path, "' has no '", key,
            "' entry: it is not a complete dnd checkpoint");
  return it->value();
}

std::string list_names(const std::vector<std::string>& names) {
  std::string out;
  const size_t shown = std::min<size_t>(names.size(), 12);
  for (size_t i = 0; i < shown; ++i) out += (i ? ", " : "") + names[i];
  if (names.size() > shown) out += str_cat(" and ", names.size() - shown, " more");
  return out;
}

std::string state_key(const torch::Tensor& p) {
  return c10::guts::to_string(p.unsafeGetTensorImpl());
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

Checkpoint load_checkpoint(const std::string& path) {
  const c10::IValue value = unpickle(path, "checkpoint");
  DND_CHECK(value.isGenericDict(), "checkpoint '", path,
            "' does not hold a dict: it is not a dnd checkpoint");
  const auto dict = value.toGenericDict();
  const auto format = dict.find("format");
  DND_CHECK(
      format != dict.end() && format->value().isString() && format->value().toStringRef() == "dnd-checkpoint",
      "'", path,
      "' is not a dnd checkpoint (no format tag); a plain state dict is imported with load_tensor_file");
  Checkpoint c;
  c.format_version = require(dict, "format_version", path).toInt();
  DND_CHECK(c.format_version <= kCheckpointFormatVersion, "checkpoint '", path, "' has format version ",
            c.format_version, " but this build reads up to ", kCheckpointFormatVersion,
            ": update the program");
  c.config_yaml = require(dict, "config", path).toStringRef();
  c.step = require(dict, "step", path).toInt();
  c.model = from_generic_dict(require(dict, "model", path).toGenericDict(), path + " [model]");
  c.ema = from_generic_dict(require(dict, "ema", path).toGenericDict(), path + " [ema]");
  c.optimizer = from_generic_dict(require(dict, "optimizer", path).toGenericDict(), path + " [optimizer]");
  c.rng = from_generic_dict(require(dict, "rng", path).toGenericDict(), path + " [rng]");
  c.extra = from_generic_dict(require(dict, "extra", path).toGenericDict(), path + " [extra]");
  return c;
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

TensorMap load_tensor_file(const std::string& path) {
  const c10::IValue value = unpickle(path, "tensor file");
  DND_CHECK(
      value.isGenericDict(), "tensor file '", path,
      "' does not hold a plain dict; in Python save it with torch.save(dict(model.state_dict()), path)");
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
    const auto it = optimizer.state().find(state_key(p.value()));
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
    auto s = std::make_unique<torch::optim::AdamWParamState>();
    s->step(step->second.item<int64_t>());
    for (const char* part : {"exp_avg", "exp_avg_sq"}) {
      const auto it = state.find(p.key() + "/" + part);
      DND_CHECK(it != state.end(), source, ": optimizer state of '", p.key(), "' lacks ", part);
      DND_CHECK(it->second.sizes() == p.value().sizes(), source, ": optimizer ", part, " of '", p.key(),
                "' has shape ", it->second.sizes(), ", parameter has ", p.value().sizes());
      auto t = it->second.to(p.value().options()).clone();
      if (std::string(part) == "exp_avg")
        s->exp_avg(t);
      else
        s->exp_avg_sq(t);
      used.insert(it->first);
    }
    const auto max_sq = state.find(p.key() + "/max_exp_avg_sq");
    if (max_sq != state.end()) {
      s->max_exp_avg_sq(max_sq->second.to(p.value().options()).clone());
      used.insert(max_sq->first);
    }
    used.insert(step->first);
    optimizer.state()[state_key(p.value())] = std::move(s);
  }
  std::vector<std::string> unexpected;
  for (const auto& kv : state) {
    if (!used.count(kv.first)) unexpected.push_back(kv.first);
  }
  DND_CHECK(unexpected.empty(), source,
            ": optimizer state for parameters the model lacks: ", list_names(unexpected));
}

}  // namespace dnd
