// `dnd import`: a file from outside brought in as a checksummed checkpoint that `dnd train` (train.init_from),
// `dnd eval` and `dnd bench` accept. Two kinds of input, both checked before anything is unpickled
// (src/core/torch_archive.h):
//   - a dnd checkpoint without its checksum (saved again by Python's torch.save, or copied without the zip
//     comment): every field is checked, its weights must fit the model its own config builds and be finite;
//   - a state dict (Python: `torch.save(model.state_dict(), path)`, e.g. weights trained with the official
//     code; or a dict holding one, {"model": ..., "epoch": 3}) with a config (`config_file` and overrides): its
//     tensors, renamed by `prefix` (without one, a file holding a single nested state dict uses that one),
//     must fit that config's model exactly; the checkpoint holds them as raw and EMA weights at step 0.
#pragma once

#include <string>
#include <vector>

namespace dnd::experiments {

struct ImportRequest {
  std::string input, output;
  std::string config_file;             // for a plain dict of tensors
  std::vector<std::string> overrides;  // key.path=value on top of config_file
  // FROM or FROM=TO: only the entries whose names start with FROM, with FROM replaced by TO (e.g.
  // "param/=noise_pred_net." puts a U-Net's state dict where the toy model has its U-Net).
  std::string prefix;
};

// Writes request.output (atomically) and returns a one-line summary; throws dnd::Error naming the file.
std::string import_file(const ImportRequest& request);

}  // namespace dnd::experiments
