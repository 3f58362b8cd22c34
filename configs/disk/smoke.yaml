# Seconds: the whole disk pipeline shrunk for tests (tiny frames, tiny networks).
name: disk-smoke
task: disk
seed: 0
disk:
  generator: {train_sequences: 4, test_sequences: 2, frames: 16, image_size: 32, distractors: 6,
              position_margin: 5, velocity_max: 0.5}
  data: {dir: runs/disk-smoke/data, prefetch_trajectories: 2}
model:
  vint: {encoder: small-cnn, small_cnn_channels: [8, 16], encoding_size: 32, attention_heads: 2,
         attention_layers: 1}
  unet: {global_cond_dim: 32, step_embed_dim: 16, down_dims: [16, 32]}
diffusion: {num_steps: 4, horizon: 2}
optim: {lr: 1.0e-3}
train: {steps: 8, log_every: 2, checkpoint_every: 4, run_dir: runs/disk-smoke/stage1, bptt_window: 3, bptt_windows: 2}
