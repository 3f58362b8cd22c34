# DnD (5s) chain on the cpu preset, stage 2 (9000 steps, as cpu_ts2.yaml) with K = 5.
extends: cpu_ts2.yaml
name: disk-cpu-5s-ts2
diffusion: {num_steps: 5}
train: {init_from: runs/disk-cpu/5s_ts1/checkpoints/latest.pt, run_dir: runs/disk-cpu/5s_ts2}
