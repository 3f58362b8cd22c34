# The disk task scaled for a 2-core CPU: 64x64 frames with 25 distractors (the paper's disk density and
# radii at a quarter of the area), the paper's motion at half scale, a small-CNN ViNT, the paper's U-Net
# levels, K = 10. Stage 1 of the chain; cpu_ts2.yaml and cpu_10s.yaml continue it.
name: disk-cpu-ts1
task: disk
seed: 0
disk:
  # 50 validation sequences: every choice and every evaluation during training uses them, never test.
  # Velocities and process noise at half the paper's (0.5 px/frame, 0.75 px), as the frame is half as wide:
  # the target then leaves the frame about as rarely as in the paper's 128 px task.
  generator: {train_sequences: 200, validation_sequences: 50, test_sequences: 50, image_size: 64,
              distractors: 25, velocity_max: 0.5, process_noise: 0.75}
  data: {dir: data/disks-cpu, position_scale: 64}
  # Stage 2 puts the prior's heatmap into every sample, as the filter does at test time (the paper: only
  # where the target is occluded).
  stage2_heatmap_always: true
  # Stage 2 moves the prior by N(0, 4^2) px where the target is visible, so the update learns to correct it
  # from the frame rather than copy it (disk.prior_noise_std; 0 = the paper).
  prior_noise_std: 4.0
model:
  vint: {encoder: small-cnn, small_cnn_channels: [32, 64, 128], encoding_size: 128, attention_heads: 4,
         attention_layers: 2}
  unet: {global_cond_dim: 128, step_embed_dim: 128, down_dims: [64, 128, 256]}
optim: {lr: 5.0e-4, warmup_steps: 100}
train: {stage: 1, steps: 1500, log_every: 50, checkpoint_every: 250, run_dir: runs/disk-cpu/ts1,
        eval_every: 250, eval_max: 8}  # eval_progress.csv: RMSE on 8 val trajectories every 250 steps
