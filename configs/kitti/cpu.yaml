# The KITTI-10 protocol on the synthetic sequences of `dnd generate-kitti` (docs/design.md §12), scaled for
# this 2-core CPU: the paper's sensor CNN (Kloss, VALID, 128-d) and "3L" U-Net [64, 128, 256] with K = 10 at
# 50x150, short stage chains, two folds at a time. `dnd crossval configs/kitti/cpu.yaml` after
# `dnd generate-kitti configs/kitti/cpu.yaml`.
name: kitti-cpu-3l
task: kitti
seed: 0
kitti:
  # Car-like smoothness: speed and turn rate change slowly (per-frame innovations of 0.25 m/s and 0.03 rad/s,
  # i.e. accelerations up to about 2.5 m/s^2), as a car's do at 10 Hz.
  generator: {speed_time: 20.0, turn_rate_time: 5.0}
  data: {dir: data/kitti-synth, folds: kitti10, cache_dir: data/kitti-synth/cache}
  # Stage 3 (BPTT over 10-frame windows, 4 per step) is the costly one: 1.2 s per step at one thread.
  # Stage 3 at 1e-4: at 3e-4 its loss jumped (docs/experiments.md).
  crossval: {run_dir: runs/kitti-cpu-3l, stages: [0, 1, 2, 3], steps: [1000, 300, 600, 200],
             lr: [1.0e-3, 3.0e-4, 3.0e-4, 1.0e-4], parallel: 2}
model:
  unet: {input_dim: 2, global_cond_dim: 133, down_dims: [64, 128, 256]}
# Normalised velocities are z-scores: clipping at 1 would truncate them. The condition (the feature and the full
# predicted state) and the estimate (one sample per step) are the paper's; the alternatives once chosen here on
# test folds (no pose in the condition, the mean of 8 samples, stage 3 with the CNN fixed) are table rows
# (the first two) and an option (train.bptt_trains_encoder=false) of their own (docs/experiments.md).
diffusion: {num_steps: 10, horizon: 4, clip_range: 5.0}
optim: {warmup_steps: 50}
train: {batch_size: 32, bptt_windows: 4, log_every: 50, checkpoint_every: 200, run_dir: runs/kitti-cpu-3l/single}
