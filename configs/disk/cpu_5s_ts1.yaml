# DnD (5s) chain on the cpu preset, stage 1: K = 5 diffusion steps (trained separately, as in the paper).
extends: cpu.yaml
name: disk-cpu-5s-ts1
diffusion: {num_steps: 5}
train: {run_dir: runs/disk-cpu/5s_ts1}
