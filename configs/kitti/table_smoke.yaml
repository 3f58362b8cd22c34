# Every row of the paper's KITTI table on tiny synthetic sequences and networks, two folds, a few steps per
# run: the whole pipeline in minutes, to try it. The protocol of the cpu table in small: every run that trains
# searches the same 2-point grid of learning rates at half its steps on seed 0, chosen per fold on that
# fold's own validation sequence, then trains at the chosen point on seeds 0 and 1; the claims are the paper's.
# `dnd generate-kitti configs/kitti/table_smoke.yaml --overwrite && dnd table configs/kitti/table_smoke.yaml`
table: {name: KITTI table (smoke), run_dir: runs/kitti-smoke-table, data: smoke.yaml, folds: [0, 1], parallel: 1,
        seeds: [0, 1], grid_points: 2, grid_fraction: 0.5,
        set: [train.eval_every=0, kitti.baseline.samples_train=8, kitti.baseline.samples_test=16,
              kitti.baseline.lstm_units=16, kitti.baseline.lstm_uni_units=8, kitti.data.eval_window=10]}
runs:
  sensor: {config: smoke.yaml, set: [train.stage=0], grid: &lr [[optim.lr=1.0e-3], [optim.lr=3.0e-4]]}
  dnd_ts1: {config: smoke.yaml, grid: *lr}
  dnd_ts2: {config: smoke.yaml, after: dnd_ts1, set: [train.stage=2], grid: *lr}
  dnd2l_ts1: {config: smoke.yaml, set: ["model.unet.down_dims=[16]", diffusion.horizon=1], grid: *lr}
  dnd2l_ts2: {config: smoke.yaml, after: dnd2l_ts1, set: ["model.unet.down_dims=[16]", diffusion.horizon=1, train.stage=2], grid: *lr}
  dekf: {config: smoke.yaml, after: sensor, set: [kitti.method=dekf, "train.init_from_modules=[sensor]", train.stage=3], grid: *lr}
  dukf: {config: smoke.yaml, after: sensor, set: [kitti.method=dukf, "train.init_from_modules=[sensor]", train.stage=3], grid: *lr}
  dmcukf: {config: smoke.yaml, after: sensor, set: [kitti.method=dmcukf, "train.init_from_modules=[sensor]", train.stage=3], grid: *lr}
  dpf: {config: smoke.yaml, after: sensor, set: [kitti.method=dpf, "train.init_from_modules=[sensor]", kitti.baseline.learned_process=true, train.stage=3], grid: *lr}
  lstm_uni: {config: smoke.yaml, after: sensor, set: [kitti.method=lstm_uni, "train.init_from_modules=[sensor]", train.stage=3], grid: *lr}
  lstm_dy: {config: smoke.yaml, after: sensor, set: [kitti.method=lstm_dy, "train.init_from_modules=[sensor]", train.stage=3], grid: *lr}
  smoother_vel: {config: smoke.yaml, after: sensor, set: [kitti.method=smoother, "train.init_from_modules=[sensor]", train.stage=3], grid: *lr}
  smoother_pos: {config: smoke.yaml, after: sensor, set: [kitti.method=smoother, "train.init_from_modules=[sensor]", kitti.baseline.smoother_loss=pos, train.stage=3], grid: *lr}
rows:
  - {name: DnD (3L), run: dnd_ts2, paper: 0.130 ± 0.011, paper_deg: 0.0534 ± 0.005}
  - {name: DnD (2L), run: dnd2l_ts2, paper: 0.142 ± 0.016, paper_deg: 0.0554 ± 0.005}
  - {name: dUKF, run: dukf, paper: 0.180 ± 0.023, paper_deg: 0.0799 ± 0.008}
  - {name: dEKF, run: dekf, paper: 0.168 ± 0.012, paper_deg: 0.0743 ± 0.007}
  - {name: dPF-M-lrn, run: dpf, paper: 0.190 ± 0.030, paper_deg: 0.0900 ± 0.014}
  - {name: dMCUKF, run: dmcukf, paper: 0.200 ± 0.030, paper_deg: 0.0820 ± 0.013}
  - {name: LSTM (uni.), run: lstm_uni, paper: 0.757 ± 0.012 (10-frame windows), paper_deg: 0.3779 ± 0.054}
  - {name: LSTM (dy.), run: lstm_dy, paper: 0.538 ± 0.057, paper_deg: 0.0788 ± 0.008}
  - {name: "E2E Loss, Vel", run: smoother_vel, paper: 0.148 ± 0.009, paper_deg: 0.0720 ± 0.006}
  - {name: "E2E Loss, Pos", run: smoother_pos, paper: 0.146 ± 0.010, paper_deg: 0.0762 ± 0.007}
  - {name: Sensor alone, run: sensor, filter: sensor}
claims:
  - DnD (3L) < dEKF
  - DnD (3L) < dUKF
  - DnD (3L) < dMCUKF
  - DnD (3L) < dPF-M-lrn
  - DnD (3L) < LSTM (uni.)
  - DnD (3L) < LSTM (dy.)
  - DnD (3L) <= DnD (2L)
