// What a .pt file (a zip archive as torch.save and LibTorch's pickle_save write it) must be before LibTorch's
// reader sees it. LibTorch's unpickler trusts its input (an empty tuple where a tensor's arguments belong, an
// empty REDUCE or persistent id crash the process), so every file is checked here first:
//   - the archive: a complete zip whose directory and every record lie inside the file, records stored
//     uncompressed under one top folder (`archive/`, or the name Python gave the file), one `data.pkl`;
//   - the checksum: ours is the archive's comment, "dnd-fnv1a64:" and the FNV-1a 64 hash (hex) of every byte
//     before the comment-length field of the end record; where present it must match;
//   - the pickle: its opcodes are walked on a typed stack and only the structure of a checkpoint or a state
//     dict is accepted: dicts, lists, tuples, strings, numbers, booleans, None, and tensors rebuilt by
//     torch._utils._rebuild_tensor_v2 / _rebuild_parameter from a ("storage", torch.<Type>Storage, key,
//     location, numel) persistent id whose record holds numel elements and covers the tensor's sizes and
//     strides. Other globals, other callables, malformed arguments, deep nesting and oversized stacks are refused.
//     A state dict's OrderedDict (Python's `torch.save(model.state_dict(), f)`, alone or inside a dict) is
//     accepted with its one BUILD of {'_metadata': ...}; LibTorch reads neither, so such a pickle is rewritten
//     into plain dicts (see `TorchArchive::rewritten`), the _metadata kept as an entry '_metadata' holding
//     {'_metadata': ...} that readers drop (src/core/checkpoint.cpp).
// Every refusal is a dnd::Error naming the file and, for the pickle, the byte offset in its data.pkl.
// No LibTorch here: the fuzz targets (fuzz/) link this alone.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace dnd {

// What the checks found beyond "acceptable".
struct TorchArchive {
  std::string top_folder;     // e.g. "archive"
  bool has_checksum = false;  // carries our checksum, and it matched (a mismatch throws)
  // Empty, or where the pickle needed rewriting: the same archive with the rewritten data.pkl, which is what
  // LibTorch's reader is then given.
  std::vector<char> rewritten;
};

// Checks `bytes` (the whole file) as above. `what` names the kind of file in messages ("checkpoint").
TorchArchive check_torch_archive(const std::vector<char>& bytes, const std::string& path, const char* what);

// Checks one data.pkl alone; `storage_bytes(key)` gives the size of record data/KEY, or -1 where there is
// none. Returns the pickle LibTorch can read in its place, or "" where it reads this one as it is.
std::string check_pickle(const char* data, size_t size,
                         const std::function<int64_t(const std::string&)>& storage_bytes, const std::string& source);

// `bytes` of a freshly written archive (whose end record has no comment) with our checksum appended.
std::vector<char> with_checksum(std::vector<char> bytes);

}  // namespace dnd
