# The toy task: the diffusion update learns a bimodal conditional distribution,
#   x | c = 0.4 c +- 0.4 + 0.08 n  (equal mixture, n ~ N(0, 1)),  c ~ U[-1, 1],
# with the reference's update step (K = 10, cosine schedule, x0 clipped to [-1, 1]).
# `dnd train configs/toy/default.yaml` prints the sampled mean, std and share of samples on a mode next to the truth.
name: toy
task: toy
seed: 0
model:
  unet:
    input_dim: 1
    global_cond_dim: 1
    step_embed_dim: 32
    down_dims: [32, 64]
diffusion:
  num_steps: 10
  horizon: 4
optim:
  lr: 2.0e-3
  warmup_steps: 50
train:
  steps: 3000
  batch_size: 64
  log_every: 100
  checkpoint_every: 500
  run_dir: runs/toy
