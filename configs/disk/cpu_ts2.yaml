# DnD (ts2) on the cpu preset: stage 2 (teacher forcing with the dead-reckoned prior) from the stage-1 run.
# 9000 steps (35-39 min on 2 cores): 1.60 px on the test set (val 1.89); 6000 steps: 1.63 (val 1.93; 2.66
# without cpu.yaml's disk.prior_noise_std). On the former full-motion task: 3.77 px after 6000, 4.51 after
# 3000 and 5.88 after 1000.
extends: cpu.yaml
name: disk-cpu-ts2
train: {stage: 2, steps: 9000, init_from: runs/disk-cpu/ts1/checkpoints/latest.pt, run_dir: runs/disk-cpu/ts2}
