# The disk task scaled for a 2-core CPU: 64x64 frames with 25 distractors (the paper's disk density and
# radii at a quarter of the area), a small-CNN ViNT, the paper's U-Net levels, K = 10. Stage 1 of the chain;
# cpu_ts2.yaml and cpu_10s.yaml continue it.
name: disk-cpu-ts1
task: disk
seed: 0
disk:
  # 50 validation sequences: the evaluations during training (eval_progress.csv) watch those, not test.
  generator: {train_sequences: 200, validation_sequences: 50, test_sequences: 50, image_size: 64,
              distractors: 25}
  data: {dir: data/disks-cpu, position_scale: 64}
  # Stage 2 puts the prior's heatmap into every sample, as the filter does at test time (the paper: only
  # where the target is occluded). After 1000 steps of stage 2 from the same stage 1 (6.19 px): 6.84 px the
  # paper's way, 5.88 this way.
  stage2_heatmap_always: true
model:
  vint: {encoder: small-cnn, small_cnn_channels: [32, 64, 128], encoding_size: 128, attention_heads: 4,
         attention_layers: 2}
  unet: {global_cond_dim: 128, step_embed_dim: 128, down_dims: [64, 128, 256]}
optim: {lr: 5.0e-4, warmup_steps: 100}
train: {stage: 1, steps: 1500, log_every: 50, checkpoint_every: 250, run_dir: runs/disk-cpu/ts1,
        eval_every: 250, eval_max: 8}  # eval_progress.csv: RMSE on 8 test trajectories every 250 steps
