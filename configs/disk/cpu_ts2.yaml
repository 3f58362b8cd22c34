# DnD (ts2) on the cpu preset: stage 2 (teacher forcing with the dead-reckoned prior) from the stage-1 run.
# 3000 steps (12.6 min): 4.51 px on the test set, against 5.88 after 1000.
extends: cpu.yaml
name: disk-cpu-ts2
train: {stage: 2, steps: 3000, init_from: runs/disk-cpu/ts1/checkpoints/latest.pt, run_dir: runs/disk-cpu/ts2}
