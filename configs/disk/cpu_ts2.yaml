# DnD (ts2) on the cpu preset: stage 2 (teacher forcing with the dead-reckoned prior) from the stage-1 run.
# 6000 steps (about 25 min alone on 2 cores): 1.63 px on the test set (2.66 without cpu.yaml's
# disk.prior_noise_std). On the former full-motion task: 3.77 px, against 4.51 after 3000 and 5.88 after 1000.
extends: cpu.yaml
name: disk-cpu-ts2
train: {stage: 2, steps: 6000, init_from: runs/disk-cpu/ts1/checkpoints/latest.pt, run_dir: runs/disk-cpu/ts2}
