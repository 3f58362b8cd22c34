# Stage 2 of the quick chain, with disk.prior_noise_std 2 (cpu.yaml: 4) and no dropout (as quick.yaml).
extends: cpu_ts2.yaml
name: disk-quick-ts2
model:
  vint: {encoder_dropout: 0.0, transformer_dropout: 0.0}
disk: {prior_noise_std: 2.0}
train: {steps: 2600, init_from: runs/disk-quick/ts1/checkpoints/latest.pt, run_dir: runs/disk-quick/ts2,
        eval_every: 0, checkpoint_every: 500}
