extends: cpu_ts2.yaml
name: disk-cpu-5s-ts2
diffusion: {num_steps: 5}
train: {init_from: runs/disk-cpu/5s_ts1/checkpoints/latest.pt, run_dir: runs/disk-cpu/5s_ts2}
