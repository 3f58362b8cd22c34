extends: cpu_10s.yaml
name: disk-quick-10s
train: {steps: 100, init_from: runs/disk-quick/ts2/checkpoints/latest.pt, run_dir: runs/disk-quick/10s}
