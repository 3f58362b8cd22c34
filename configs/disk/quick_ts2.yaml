# Stage 2 of the quick chain, with disk.prior_noise_std 2 (cpu.yaml: 4).
extends: cpu_ts2.yaml
name: disk-quick-ts2
disk: {prior_noise_std: 2.0}
train: {steps: 600, init_from: runs/disk-quick/ts1/checkpoints/latest.pt, run_dir: runs/disk-quick/ts2}
