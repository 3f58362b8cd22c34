# DnD (10s) on the cpu preset: stage 3 (backpropagation through time over windows of the K = 10 filter)
# from the stage-2 run. The per-image encoder stays as stage 2 left it (from ts2's 4.51 px: 4.83 px so,
# 5.24 with it trained; lr 3e-5 instead of 1e-4 with it trained: 5.31). One intra-op thread: the unrolled
# chain of small U-Net calls runs about twice as fast as at two (0.8 against 0.4 steps/s).
extends: cpu.yaml
name: disk-cpu-10s
runtime: {threads: 1}
optim: {lr: 1.0e-4, warmup_steps: 20}
train: {stage: 3, steps: 200, init_from: runs/disk-cpu/ts2/checkpoints/latest.pt, run_dir: runs/disk-cpu/10s,
        bptt_window: 8, bptt_windows: 4, bptt_trains_encoder: false, log_every: 10, checkpoint_every: 50,
        eval_every: 50}
