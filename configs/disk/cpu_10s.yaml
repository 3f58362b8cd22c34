# DnD (10s) on the cpu preset: stage 3 (backpropagation through time over windows of the K = 10 filter)
# from the stage-2 run, at lr 1e-5 with the per-image encoder kept as stage 2 left it. One intra-op thread:
# the unrolled chain of small U-Net calls runs about twice as fast as at two.
extends: cpu.yaml
name: disk-cpu-10s
runtime: {threads: 1}
optim: {lr: 1.0e-5, warmup_steps: 20}
train: {stage: 3, steps: 200, init_from: runs/disk-cpu/ts2/checkpoints/latest.pt, run_dir: runs/disk-cpu/10s,
        bptt_window: 8, bptt_windows: 4, bptt_trains_encoder: false, log_every: 10, checkpoint_every: 50,
        eval_every: 50}
