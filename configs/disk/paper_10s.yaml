# DnD (10s): stage 3 (BPTT through the K = 10 filter over windows of 8 steps) from the stage-2 run.
extends: paper.yaml
name: disk-paper-10s
train: {stage: 3, steps: 50000, init_from: runs/disk-paper/ts2/checkpoints/latest.pt, run_dir: runs/disk-paper/10s,
        bptt_window: 8, bptt_windows: 8}
