# DnD (ts2) on the cpu preset: stage 2 (teacher forcing with the dead-reckoned prior) from the stage-1 run,
# 9000 steps.
extends: cpu.yaml
name: disk-cpu-ts2
train: {stage: 2, steps: 9000, init_from: runs/disk-cpu/ts1/checkpoints/latest.pt, run_dir: runs/disk-cpu/ts2}
