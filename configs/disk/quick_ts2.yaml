extends: cpu_ts2.yaml
name: disk-quick-ts2
train: {steps: 600, init_from: runs/disk-quick/ts1/checkpoints/latest.pt, run_dir: runs/disk-quick/ts2}
