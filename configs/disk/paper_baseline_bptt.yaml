# The paper preset's end-to-end baselines (backprop_kf, lstm, transformer; set disk.method): the sensor starts
# from VinT (w.o. pred)'s EMA weights (train.init_from, set by the table), the head from scratch, then BPTT
# through the method's recursion over 8 windows of 32 steps per trajectory.
extends: paper.yaml
name: disk-paper-baseline
disk: {use_prediction: false}
model:
  vint: {context_size: 3}
train: {stage: 3, steps: 50000, init_from_weights: ema, init_from_modules: [vision_encoder], bptt_window: 32,
        bptt_windows: 8, run_dir: runs/disk-paper/baseline}
