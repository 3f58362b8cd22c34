# Seconds: the KITTI pipeline shrunk for tests (tiny synthetic sequences, tiny networks,
# a few steps per stage).
name: kitti-smoke
task: kitti
seed: 0
kitti:
  generator: {frames: [40, 40, 40, 40, 40, 40, 40, 40, 40, 40, 40], image_width: 96, image_height: 32}
  data: {dir: runs/kitti-smoke/data, image_height: 24, image_width: 72, eval_window: 20, train_window: 4,
         train_stride: 2}
  crossval: {run_dir: runs/kitti-smoke/crossval, stages: [0, 1, 2, 3], steps: [3, 3, 3, 2],
             lr: [1.0e-3, 1.0e-3, 1.0e-3, 1.0e-4]}
model:
  kitti_cnn: {channels: [4, 4, 4, 4], hidden_dim: 16, feature_dim: 16}
  unet: {global_cond_dim: 21, step_embed_dim: 16, down_dims: [16, 32]}
diffusion: {num_steps: 4, horizon: 2, clip_range: 5.0}
optim: {lr: 1.0e-3}
train: {steps: 4, batch_size: 8, bptt_windows: 2, log_every: 2, checkpoint_every: 2,
        run_dir: runs/kitti-smoke/stage1}
