# The paper's disk-tracking experiment (reference_dnd.md): 500/100 sequences of 100 frames at 128x128 with
# 100 distractors, EfficientNet-B0 ViNT (4 layers, 256-d), U-Net [64, 128, 256], K = 10, AdamW 1e-4.
name: disk-paper
task: disk
seed: 0
disk:
  data:
    dir: data/disks-paper
