# The paper's KITTI-10 setting (docs/design.md §9-§11) for the real dataset: point kitti.data.dir at a
# KITTI odometry download (sequences/NN/image_{2,3}, poses/NN.txt) and run `dnd crossval configs/kitti/paper.yaml`.
# Sensor CNN as Kloss et al. (VALID padding, 128-d feature), "3L" U-Net [64, 128, 256], K = 10 diffusion steps,
# condition = concat(feature, normalised predicted state). The paper's protocol: stage 1 (teacher forcing with a
# zero prediction) then stage 2 (the ground-truth prediction with probability 0.5), one sample per step. The
# paper does not state its optimiser steps or batch size; the stage lengths below are this project's choice.
# Each fold holds one training sequence out for validation (kitti.data.val_sequences). What this project adds
# (stage 0 sensor pretraining, stage 3, the mean of several samples, no pose in the condition, a frozen
# encoder) are rows of their own in configs/kitti/table_paper.yaml.
name: kitti-paper-3l
task: kitti
seed: 0
kitti:
  data: {dir: data/kitti, layout: raw, folds: kitti10, image_height: 50, image_width: 150, dt: 0.103,
         val_sequences: 1}
  crossval: {run_dir: runs/kitti-paper-3l, stages: [1, 2], steps: [20000, 20000], lr: [1.0e-4, 1.0e-4], parallel: 1}
  prior_ground_truth_probability: 0.5
model:
  kitti_cnn: {padding: valid, channels: [16, 16, 16, 16], feature_dim: 128, dropout: 0.3}
  unet: {input_dim: 2, global_cond_dim: 133, down_dims: [64, 128, 256]}
diffusion: {num_steps: 10, horizon: 4, clip_range: 5.0}  # normalised velocities are z-scores: clipping at 1 truncates them
optim: {lr: 1.0e-4, warmup_steps: 500}
train: {batch_size: 64, bptt_windows: 8, log_every: 200, checkpoint_every: 2000}
