# Stage 3 of the quick chain: 50 steps at cpu_10s.yaml's lr 1e-5, no dropout (as quick.yaml).
extends: cpu_10s.yaml
name: disk-quick-10s
model:
  vint: {encoder_dropout: 0.0, transformer_dropout: 0.0}
train: {steps: 50, init_from: runs/disk-quick/ts2/checkpoints/latest.pt, run_dir: runs/disk-quick/10s}
