# DnD (5s) on the cpu preset: stage 3 with K = 5, from the K = 5 chain's stage 2.
extends: cpu_10s.yaml
name: disk-cpu-5s
diffusion: {num_steps: 5}
train: {init_from: runs/disk-cpu/5s_ts2/checkpoints/latest.pt, run_dir: runs/disk-cpu/5s}
