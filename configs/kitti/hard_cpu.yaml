# cpu.yaml on a synthetic set with the one-frame hard cases of real drives turned on (kitti.generator; each
# rate below is per frame): sensor noise, exposure flicker, dropped frames (the previous image repeated while
# the car moves) and occluders that cover half the view for one frame.
# `dnd generate-kitti configs/kitti/hard_cpu.yaml && dnd crossval configs/kitti/hard_cpu.yaml`.
# The rates are chosen so that the sensor's errors are large and short-lived, which is what a filter's
# dynamics prior can remove: on the validation sequences of folds 0, 3 and 6 the stage-0 sensor alone scores
# 0.139 / 0.120 / 0.121 m/m here against 0.063 / 0.025 / 0.078 on the clean set, the dEKF started from it
# 0.132 / 0.089 / 0.100 (paired below the sensor by 2.4, 5.2 and 3.1 SE), and dead reckoning drifts to
# 0.236 / 0.336 / 0.650 (README, "What the synthetic sets can and cannot show"). The lasting cases (motion
# blur, texture-poor stretches, occluders over several frames) are left off: their errors outlast a
# filter's memory and raise the sensor's bias rather than its noise (hard_all_cpu.yaml has them all).
extends: cpu.yaml
name: kitti-hard-cpu-3l
kitti:
  generator:
    pixel_noise_std: 8.0          # grey levels of the 300x100 PNG (about 4 after the reader's 2x area resize)
    flicker_std: 0.2              # gain factor exp(N(0, 0.2^2)) per frame
    drop_rate: 0.08               # single repeated frames: about 8 % of frames
    drop_burst_max: 1
    occluder_rate: 0.05           # a near object over half the width for one frame: about 5 % of frames
    occluder_frames: 1
    occluder_fraction: 0.5
  data: {dir: data/kitti-hard-transient, cache_dir: data/kitti-hard-transient/cache}
  crossval: {run_dir: runs/kitti-hard-cpu-3l}
train: {run_dir: runs/kitti-hard-cpu-3l/single}
