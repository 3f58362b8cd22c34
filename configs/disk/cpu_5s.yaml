# DnD (5s) on the cpu preset: stage 3 with K = 5. Test RMSE 1.74 px (visible 1.31, occluded 6.65), from the
# K = 5 chain's ts1 5.07 and ts2 1.75 (session 9; K = 10: 4.93, 1.60, 1.51).
extends: cpu_10s.yaml
name: disk-cpu-5s
diffusion: {num_steps: 5}
train: {init_from: runs/disk-cpu/5s_ts2/checkpoints/latest.pt, run_dir: runs/disk-cpu/5s}
