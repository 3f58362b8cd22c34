# DnD (10s) on the cpu preset: stage 3 (backpropagation through time over windows of the K = 10 filter)
# from the stage-2 run, at lr 1e-5 with the per-image encoder kept as stage 2 left it. From the preset's ts2
# (9000 steps, 1.60 px): 1.51 (1.48-1.51 over the evaluation seeds 0-7, median 1.50; val 1.63). From the
# 6000-step ts2 (1.63 px): 1.56, with 800 steps also 1.56 (from ts2 with disk.prior_noise_std 2, 1.64 px:
# 1.72). On the former full-motion task, from the 3000-step ts2 (4.51 px): 4.27 px so; 4.83 at lr 1e-4; 5.24
# with the encoder trained at lr 1e-4, 5.31 at 3e-5; 4.43 with 400 steps; 4.48 with 2 windows of 16 steps;
# from the 6000-step ts2 (3.77 px): 3.81. One intra-op thread: the unrolled chain of small U-Net calls runs
# about twice as fast as at two (0.8 against 0.4 steps/s).
extends: cpu.yaml
name: disk-cpu-10s
runtime: {threads: 1}
optim: {lr: 1.0e-5, warmup_steps: 20}
train: {stage: 3, steps: 200, init_from: runs/disk-cpu/ts2/checkpoints/latest.pt, run_dir: runs/disk-cpu/10s,
        bptt_window: 8, bptt_windows: 4, bptt_trains_encoder: false, log_every: 10, checkpoint_every: 50,
        eval_every: 50}
