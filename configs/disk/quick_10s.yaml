# Stage 3 of the quick chain: 30 steps at cpu_10s.yaml's lr 1e-5, no dropout (as quick.yaml), from the
# weights stage 2 is evaluated with (its EMA; a 30-step run's own EMA is close to its raw weights).
extends: cpu_10s.yaml
name: disk-quick-10s
model:
  vint: {encoder_dropout: 0.0, transformer_dropout: 0.0}
train: {steps: 30, init_from: runs/disk-quick/ts2/checkpoints/latest.pt, init_from_weights: ema,
        run_dir: runs/disk-quick/10s, eval_every: 0}
