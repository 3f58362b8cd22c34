# The paper's disk-tracking experiment, stage 1 (DnD (ts1)); paper_ts2.yaml and paper_10s.yaml continue it.
# 500/100 sequences of 100 frames at 128x128 with 100 distractors, EfficientNet-B0 ViNT (4 layers, 256-d),
# U-Net [64, 128, 256], K = 10, AdamW 1e-4 with 4 epochs of warm-up, one trajectory per step; the reference
# trains 400 epochs of 500 trajectories per run. All model and data values are the built-in defaults.
name: disk-paper-ts1
task: disk
seed: 0
disk:
  data: {dir: data/disks-paper}
train: {stage: 1, steps: 200000, log_every: 500, checkpoint_every: 5000, run_dir: runs/disk-paper/ts1}
optim: {lr: 1.0e-4, warmup_steps: 2000}
