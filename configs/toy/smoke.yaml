# Seconds: the toy task shrunk for tests and a first look.
extends: default.yaml
name: toy-smoke
train:
  steps: 200
  log_every: 20
  checkpoint_every: 100
  run_dir: runs/toy-smoke
