# The data and networks of the smoke table (table_smoke.yaml): the smoke preset with a val split, which the
# Piecewise KF's R and the evaluations during training use.
extends: smoke.yaml
name: disk-smoke-table
disk:
  generator: {validation_sequences: 2}
  data: {dir: runs/disk-smoke-table/data}
train: {bptt_window: 3, bptt_windows: 2}
