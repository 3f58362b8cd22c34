# The README's main job: the cpu preset with shorter stages, so that data, stages 1-3 and their evaluations
# finish in about 8 minutes on 2 cores. Stage 1 here; quick_ts2.yaml and quick_10s.yaml continue it.
extends: cpu.yaml
name: disk-quick-ts1
train: {steps: 1000, run_dir: runs/disk-quick/ts1}
