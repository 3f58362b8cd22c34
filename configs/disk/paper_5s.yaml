# DnD (5s): the same chain with K = 5 (run paper.yaml and paper_ts2.yaml with diffusion.num_steps=5 and their
# own run folders first, e.g. `dnd train configs/disk/paper.yaml diffusion.num_steps=5 train.run_dir=runs/disk-paper/5s_ts1`).
extends: paper_10s.yaml
name: disk-paper-5s
diffusion: {num_steps: 5}
train: {init_from: runs/disk-paper/5s_ts2/checkpoints/latest.pt, run_dir: runs/disk-paper/5s}
