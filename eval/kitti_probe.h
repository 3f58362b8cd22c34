// A linear probe of what a KITTI checkpoint's sensor CNN encodes: ridge regression from its frozen features
// f_t (F,) to the truth's (v, omega), fitted on the fold's training samples and scored on its validation
// (or test) sequence, beside the CNN's own velocity head and the training mean. It separates a CNN that
// does not see the motion from an update or filter that does not use what the CNN sees (e.g. DnD trained
// without stage 0, whose velocity head is never trained, against the stage-0 sensor).
// `dnd eval CHECKPOINT --split val --linear-probe`.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dnd::eval {

struct KittiProbeResult {
  std::string checkpoint, split;
  int64_t fold = 0, train_samples = 0, eval_samples = 0, feature_dim = 0;
  double ridge = 0;
  // RMSE on the evaluated samples in m/s and deg/s
  double probe_v = 0, probe_omega = 0;  // the ridge regression on the features
  double head_v = 0, head_omega = 0;    // the CNN's velocity head as the checkpoint holds it
  double mean_v = 0, mean_omega = 0;    // the training samples' mean (the scale of the task)
};

// Every sample of the fold's training sequences fits the probe (features standardised on them, a bias, the
// penalty ridge * samples on the weights); `split` is "val" or "test". Writes OUT_DIR/linear_probe.json when
// out_dir is not empty.
KittiProbeResult kitti_linear_probe(const std::string& checkpoint, const std::string& split, bool use_raw,
                                    const std::vector<std::string>& overrides, const std::string& out_dir,
                                    double ridge = 1e-3);

std::string kitti_probe_markdown(const KittiProbeResult& result);

}  // namespace dnd::eval
