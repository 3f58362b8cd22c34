# The README's main job: the cpu preset with shorter stages, so that data, stages 1-3 and their evaluations
# finish in about 10 minutes on 2 cores. Stage 1 here; quick_ts2.yaml and quick_10s.yaml continue it.
# Without the encoder's and the transformer's dropout: short runs end lower on val (docs/experiments.md).
# No evaluations during training (the val table after each stage remains); a checkpoint every 500 steps.
extends: cpu.yaml
name: disk-quick-ts1
model:
  vint: {encoder_dropout: 0.0, transformer_dropout: 0.0}
train: {steps: 1000, run_dir: runs/disk-quick/ts1, eval_every: 0, checkpoint_every: 500}
