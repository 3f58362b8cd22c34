extends: paper.yaml
name: disk-paper-ts2
train: {stage: 2, init_from: runs/disk-paper/ts1/checkpoints/latest.pt, run_dir: runs/disk-paper/ts2}
