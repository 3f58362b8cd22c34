# Stage 3 of the quick chain: 100 steps at cpu_10s.yaml's lr 1e-5.
extends: cpu_10s.yaml
name: disk-quick-10s
train: {steps: 100, init_from: runs/disk-quick/ts2/checkpoints/latest.pt, run_dir: runs/disk-quick/10s}
