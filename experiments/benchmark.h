// Micro-benchmarks of the foundation pieces (printed and optionally written as JSON):
//   unet_forward_b1      ConditionalUnet1D forward, batch 1, inference mode (one update-step call)
//   update_sample_b1     DiffusionUpdate::sample at batch 1: K U-Net calls + scheduler steps
//   train_step           one optimiser step of the DiffusionUpdate at train.batch_size (loss, backward,
//   AdamW)
// With task: disk (what = "all" or "filter"), first the filter at batch 1 at K = 5, 10 and the config's K,
// its parts and training (experiments/disk_benchmark.h):
//   filter_step_b1_kK                   one online DiskDndFilter::step (the frame and the heatmap encoded,
//                                       the transformer, K U-Net calls)
//   filter_step_b1_kK_beside            the same with the heatmap encoded on a side thread while the frame
//                                       is encoded (measured at one intra-op thread only, --threads 1)
//   filter_pipelined_b1_kK[_table]      per frame over a recorded sequence of disk.generator.frames frames
//                                       encoded ahead on both threads (DiskDndFilter::run_pipelined; one
//                                       intra-op thread): the throughput, where filter_step_b1_kK is the latency
//   filter_pipelined_b1_kK_table_single_frames  the same with one frame per encoder call on the side thread
//                                       (run_pipelined's frames_per_call 1; the rows above encode up to
//                                       DiskDndFilter::kFramesPerEncoderCall = 8)
//   reference_step_b1_kK                the official Python filter's way of stepping: the C + 1 context frames
//                                       and the heatmap re-encoded by the encoder's modules (default layout,
//                                       no fused kernels), the U-Net module called K times
//   heatmap_token_table_build           building the table of every heatmap's token (one call, its time)
//   filter_step_b1_kK_table             the step with the heatmap's token looked up in that table
//   heatmap_token_lookup_b1             the look-up alone
//   sensor_encode_image_b1              ViNT's per-image encoder on one image
//   sensor_encode_frame_and_heatmap_b1  the same on two images in one call, as a step encodes them
//   sensor_encode_images_b8             the same on 8 images in one call (images/s)
//   sensor_aggregate_b1                 ViNT's transformer over the tokens
//   sensor_aggregate_b1_modules         the same with LibTorch's linear layers (no few-rows kernel)
//   unet_call_b1                        one U-Net call as the filter makes it (UnetInference; K per step)
//   heatmap_b1                          rendering and normalising the prediction heatmap
//   data_load_trajectory                reading one trajectory of the train split (frames, labels)
//   train_step_stageS                   one optimiser step of stage S = 1, 2, 3 on one trajectory, with its
//                                       samples per step and the peak resident memory (needs the train split)
// With task: kitti (what = "all" or "filter"), one filter step at batch 1 of the DnD filter and every
// baseline (kitti_filter_step_b1_<name>, src/filters/kitti_methods.h), freshly initialised.
// With task: disk and what = "training" (needs the generated train split), the paper's stagewise-versus-
// end-to-end comparison, one optimiser step on the same trajectory each:
//   train_trajectory_teacher_forcing    stage 2: the trajectory's samples in parallel
//   train_trajectory_bptt_whole_trajectory  stage 3 over one window of the whole trajectory (T - t0 steps)
//   train_epoch_*                       the same times the train split's trajectories (calls = that count)
// With what = "peak" (any task), and after every group whose rows count their work, this machine's peaks
// (peak_gemm_n1024, peak_depthwise_3x3, peak_copy_16mib, peak_copy_256mib; experiments/bench_work.h), and for
// each counted row its arithmetic, bytes and "% of peak".
// Each is the median over repeated calls after warm-up calls. Sizes come from the config.
#pragma once

#include <string>
#include <vector>

#include "src/core/config.h"

namespace dnd::experiments {

// Arithmetic and memory traffic of one call (experiments/bench_work.h); all zero = not counted.
struct BenchWork {
  double dense_flops = 0;      // dense convolutions (groups 1), forward and backward
  double depthwise_flops = 0;  // grouped (depthwise) convolutions
  double matmul_flops = 0;     // matrix products (mm, addmm, bmm, baddbmm)
  double conv_bytes = 0;       // operands and results of the convolutions
  double matmul_bytes = 0;     // and of the matrix products
  double copy_bytes = 0;       // read and written by a plain copy (the bandwidth row)
  double flops() const { return dense_flops + depthwise_flops + matmul_flops; }
  double bytes() const { return conv_bytes + matmul_bytes + copy_bytes; }
  bool counted() const { return flops() > 0 || bytes() > 0; }
};

struct BenchResult {
  std::string name;
  double median_ms = 0;
  double min_ms = 0;
  int64_t calls = 0;
  int64_t items_per_call = 0;  // what one call processes (training samples, trajectories, images); 0 = none
  std::string item;            // the unit of items_per_call
  double peak_mib = 0;         // the process's peak resident memory while the rows ran; 0 = not measured
  bool filter_step = false;    // one call is one filter step (or, for the frame-averaged rows, per frame)
  int64_t diffusion_steps = 0; // K of a disk filter row (its reference_step_b1_kK is the same K); 0 = none
  BenchWork work;              // of one call, where counted (the parts, training steps and the peak rows)
};

// `what` is "all" or one of the names above; `min_seconds` is the measuring time per benchmark.
std::vector<BenchResult> run_benchmarks(const Config& config, const std::string& what, double min_seconds);

// {"runtime": "...", "peak_rss_mib": ..., "results": [{"name": ..., "median_ms": ..., "min_ms": ..., "calls": ...,
// and where they apply "steps_per_s", "items_per_call", "item", "items_per_s", "peak_rss_mib"}, ...]}
std::string bench_json(const std::vector<BenchResult>& results, const std::string& runtime);

// The derived lines printed after the rows: steps/s of every filter row with its speed-up over the
// reference's way at the same K, the parts of the table step, items/s and peak memory of the training and
// data rows, the table's build, and the end-to-end / stagewise epoch ratio.
std::string bench_summary(const std::vector<BenchResult>& results);

}  // namespace dnd::experiments
