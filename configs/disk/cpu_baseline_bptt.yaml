# The cpu preset's end-to-end baselines (backprop_kf, lstm, transformer; set disk.method): the sensor starts
# from VinT (w.o. pred)'s EMA weights (train.init_from, set by the table), the head from scratch, then BPTT
# through the method's recursion over 4 windows of 32 steps per trajectory.
extends: cpu.yaml
name: disk-cpu-baseline
disk: {use_prediction: false}
model:
  vint: {context_size: 3}
optim: {lr: 2.0e-4, warmup_steps: 100}
train: {stage: 3, steps: 3000, init_from_weights: ema, init_from_modules: [vision_encoder], bptt_window: 32,
        bptt_windows: 4, run_dir: runs/disk-cpu/baseline}
