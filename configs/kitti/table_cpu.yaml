# Every row of the paper's KITTI table (Table III) on the synthetic KITTI-layout sequences, all 10 folds, sized
# for a 2-core CPU: the cpu.yaml sensor CNN and U-Nets, short training runs. Each fold's validation sequence
# (kitti.data.val_sequences) is held out of training; every choice of a fold is made on it alone.
# `dnd generate-kitti configs/kitti/table_cpu.yaml && dnd table configs/kitti/table_cpu.yaml`
# Protocol (experiments/table_runs.h): every run that trains searches a 3-point grid at a fifth of its steps on
# seed 0, the point chosen per fold on that fold's own validation sequence (never its test sequence), then
# trains at the chosen point on seed 0 at its full steps; the filters', LSTMs' and smoothers' 200-step runs
# search theirs at the full steps (grid_fraction: 1, the chosen point is then the final run): their top noise
# rate, the best on validation after 40 steps, runs away by 200 (docs/experiments.md, "A choice at a fifth of
# the steps"), and at the full steps they cost little; test is evaluated once; the (v, omega) beliefs are
# scored, DnD's with 16 reverse-diffusion samples. One seed, for the 2-core machine's time: the claims are
# paired over the 10 folds (a preset that extends this one with `table: {seeds: [0, 1, 2]}` trains three). The
# grids: the learning rate at half, once and twice the value below for the sensor, DnD and the LSTMs, whose
# parts all train from their start; for the filters and smoothers, which keep the sensor and train its noise
# models (and dPF's process and likelihood), the learning rate of those parts (`filter.*`) at 1, 10 and 100
# times the rest's, since at 1 they move by about 1 % in 200 steps (docs/experiments.md, "Do the baselines'
# learned parts move?"). Steps and learning rates are this project's choice, fixed before any run; the rows that
# differ from the paper's protocol (the mean of 8 samples, 3x the steps, the stage-0 sensor without the pose)
# are rows of their own, not choices.
# Cost on a 2-core machine (--parallel 2): the grid-free table's 1.5 h of runs (2.2 h with the 3x-steps row),
# its sensor and DnD runs times 1.6 (the grid adds 3 x 0.2) and its filter, LSTM and smoother runs (0.8 h)
# times 3, about 4.5 h, plus about 20 min of evaluation. Resumable, fold by fold: every row's evaluation of a fold is recorded as soon as its run finishes, so
# the table continues on another machine from the files `dnd table PRESET --progress-files` lists (no
# checkpoints), retraining only the runs in progress and those a still-needed run starts from.
table: {name: KITTI table (cpu), run_dir: runs/kitti-cpu-table, data: cpu.yaml, parallel: 2,
        seeds: [0], grid_points: 3, grid_fraction: 0.2, belief_samples: 16,
        set: [train.eval_every=0, kitti.condition_on_pose=true, diffusion.estimate_samples=1]}
runs:
  # The sensor CNN pretrained on the velocities (stage 0): every filter baseline starts from its CNN
  # (train.init_from_modules), as Kloss et al. pretrain their observation model.
  sensor: {config: cpu.yaml, set: [train.stage=0, train.steps=1000, optim.lr=1.0e-3, train.batch_size=32],
           grid: [[optim.lr=5.0e-4], [optim.lr=1.0e-3], [optim.lr=2.0e-3]]}
  # DnD as the paper trains it: stage 1 (zero prediction) then stage 2 (the truth's prediction with p = 0.5).
  dnd_ts1: {config: cpu.yaml, set: [train.stage=1, train.steps=600, optim.lr=3.0e-4], grid: &lr
              [[optim.lr=1.5e-4], [optim.lr=3.0e-4], [optim.lr=6.0e-4]]}
  dnd_ts2: {config: cpu.yaml, after: dnd_ts1, set: [train.stage=2, train.steps=600, optim.lr=3.0e-4], grid: *lr}
  dnd2l_ts1: {config: cpu_2l.yaml, set: [train.stage=1, train.steps=600, optim.lr=3.0e-4], grid: *lr}
  dnd2l_ts2: {config: cpu_2l.yaml, after: dnd2l_ts1, set: [train.stage=2, train.steps=600, optim.lr=3.0e-4],
              grid: *lr}
  # This project's additions (cpu.yaml's chain without its stage 3, which table_paper.yaml has): the paper's
  # protocol at three times the steps (its CNN learns only through the diffusion loss, slowly; docs/experiments.md),
  # and the pretrained sensor with no pose in the condition.
  dnd_long_ts1: {config: cpu.yaml, set: [train.stage=1, train.steps=1800, optim.lr=3.0e-4], grid: *lr}
  dnd_long_ts2: {config: cpu.yaml, after: dnd_long_ts1, set: [train.stage=2, train.steps=1800, optim.lr=3.0e-4],
                 grid: *lr}
  dnd_chain_ts1: {config: cpu.yaml, after: sensor, set: [kitti.condition_on_pose=false, train.stage=1,
                                                         train.steps=200, optim.lr=3.0e-4], grid: *lr}
  dnd_chain_ts2: {config: cpu.yaml, after: dnd_chain_ts1, set: [kitti.condition_on_pose=false, train.stage=2,
                                                                train.steps=600, optim.lr=3.0e-4], grid: *lr}
  dekf: {config: cpu.yaml, after: sensor, set: [kitti.method=dekf, "train.init_from_modules=[sensor]", train.stage=3,
                                                train.steps=200, optim.lr=3.0e-4, train.bptt_windows=8],
         grid: &noise_lr [["optim.lr_scales=[filter.=1]"], ["optim.lr_scales=[filter.=10]"],
                          ["optim.lr_scales=[filter.=100]"]], grid_fraction: 1}
  dukf: {config: cpu.yaml, after: sensor, set: [kitti.method=dukf, "train.init_from_modules=[sensor]", train.stage=3,
                                                train.steps=200, optim.lr=3.0e-4, train.bptt_windows=8],
         grid: *noise_lr, grid_fraction: 1}
  dmcukf: {config: cpu.yaml, after: sensor, set: [kitti.method=dmcukf, "train.init_from_modules=[sensor]",
                                                  train.stage=3, train.steps=200, optim.lr=3.0e-4,
                                                  train.bptt_windows=8], grid: *noise_lr, grid_fraction: 1}
  dpf: {config: cpu.yaml, after: sensor, set: [kitti.method=dpf, "train.init_from_modules=[sensor]",
                                              kitti.baseline.learned_process=true, train.stage=3, train.steps=200,
                                              optim.lr=3.0e-4, train.bptt_windows=8],
        grid: *noise_lr, grid_fraction: 1}
  lstm_uni: {config: cpu.yaml, after: sensor, set: [kitti.method=lstm_uni, "train.init_from_modules=[sensor]",
                                                    train.stage=3, train.steps=200, optim.lr=3.0e-4,
                                                    train.bptt_windows=8], grid: *lr, grid_fraction: 1}
  lstm_dy: {config: cpu.yaml, after: sensor, set: [kitti.method=lstm_dy, "train.init_from_modules=[sensor]",
                                                  train.stage=3, train.steps=200, optim.lr=3.0e-4,
                                                  train.bptt_windows=8], grid: *lr, grid_fraction: 1}
  smoother_vel: {config: cpu.yaml, after: sensor, set: [kitti.method=smoother, "train.init_from_modules=[sensor]",
                                                       train.stage=3, train.steps=200, optim.lr=3.0e-4,
                                                       train.bptt_windows=8], grid: *noise_lr, grid_fraction: 1}
  smoother_pos: {config: cpu.yaml, after: sensor, set: [kitti.method=smoother, "train.init_from_modules=[sensor]",
                                                       kitti.baseline.smoother_loss=pos, train.stage=3,
                                                       train.steps=200, optim.lr=3.0e-4, train.bptt_windows=8],
                 grid: *noise_lr, grid_fraction: 1}
rows:
  - {name: DnD (3L), run: dnd_ts2, paper: 0.130 ± 0.011, paper_deg: 0.0534 ± 0.005}
  - {name: DnD (2L), run: dnd2l_ts2, paper: 0.142 ± 0.016, paper_deg: 0.0554 ± 0.005}
  - {name: "DnD (3L), mean of 8 samples", run: dnd_ts2, set: [diffusion.estimate_samples=8]}
  - {name: "DnD (3L), 3x the steps", run: dnd_long_ts2}
  - {name: "DnD (3L), stage 0 sensor, no pose in the condition", run: dnd_chain_ts2}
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
  # Whether the set rewards filtering: each Gaussian filter below the sensor it starts from and below the
  # process model alone.
  - dEKF < Sensor alone
  - dUKF < Sensor alone
  - dMCUKF < Sensor alone
  - dEKF < Dead reckoning (process model alone)
  - dUKF < Dead reckoning (process model alone)
  - dMCUKF < Dead reckoning (process model alone)
