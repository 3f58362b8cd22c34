# Stage 3 of the quick chain: 100 steps at cpu_10s.yaml's lr 1e-5: 4.38 px after stage 2, 4.08 after this.
# On the former full-motion task, at 1e-4 the RMSE rose from 6.26 px after stage 2 to 8.15; at 1e-5 to 6.49.
extends: cpu_10s.yaml
name: disk-quick-10s
train: {steps: 100, init_from: runs/disk-quick/ts2/checkpoints/latest.pt, run_dir: runs/disk-quick/10s}
