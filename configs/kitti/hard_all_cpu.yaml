# cpu.yaml on a synthetic set with every hard case of real drives turned on (kitti.generator; each rate below
# is per frame), the lasting ones included: sensor noise, motion blur, exposure flicker, dropped frames,
# transient occluders and texture-poor stretches.
# `dnd generate-kitti configs/kitti/hard_all_cpu.yaml && dnd crossval configs/kitti/hard_all_cpu.yaml`.
# On the validation sequences of folds 0, 3 and 6 the stage-0 sensor alone scores 0.173 / 0.112 / 0.129 m/m
# here against 0.063 / 0.025 / 0.078 on the clean set, but a filter of its velocities gains little (fold 0: the
# dEKF 0.168 against 0.173): blur at speed, 20-frame texture-poor stretches and 5-frame occluders make errors
# that last longer than a filter's memory (docs/experiments.md). hard_cpu.yaml keeps the one-frame cases.
extends: cpu.yaml
name: kitti-hard-all-cpu-3l
kitti:
  generator:
    pixel_noise_std: 8.0          # grey levels of the 300x100 PNG (about 4 after the reader's 2x area resize)
    motion_blur_exposure: 0.05    # s: half the frame interval
    flicker_std: 0.1              # gain factor exp(N(0, 0.1^2)) per frame
    drop_rate: 0.03               # bursts of 1-3 repeated frames: about 6 % of frames
    drop_burst_max: 3
    occluder_rate: 0.02           # a near object over 30 % of the width for 5 frames: about 9 % of frames
    occluder_frames: 5
    occluder_fraction: 0.3
    featureless_rate: 0.01        # 20-frame stretches of uniform road: about 17 % of frames
    featureless_frames: 20
  data: {dir: data/kitti-hard, cache_dir: data/kitti-hard/cache}
  crossval: {run_dir: runs/kitti-hard-all-cpu-3l}
train: {run_dir: runs/kitti-hard-all-cpu-3l/single}
