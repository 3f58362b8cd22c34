# Every row of the paper's KITTI table (Table III) on the real KITTI-10 (point kitti.data.dir of paper.yaml at an
# odometry download), all 10 folds, with the paper's protocol for DnD (stages 1 and 2) and the baselines' recipes
# (Kloss et al.: the observation model pretrained, then the filter end to end over 10-frame windows, lr 1e-4,
# batch 16; Yi et al. for the smoother and LSTM (uni.)). Optimiser steps are this project's choice.
# `dnd table configs/kitti/table_paper.yaml` (a cluster: one job per `--run NAME --fold K`).
table: {name: KITTI table (paper), run_dir: runs/kitti-paper-table, data: paper.yaml, parallel: 1}
runs:
  # The sensor CNN pretrained on the velocities (stage 0): every filter baseline starts from its CNN
  # (train.init_from_modules), as Kloss et al. pretrain their observation model.
  sensor: {config: paper.yaml, set: [train.stage=0, train.steps=20000, optim.lr=1.0e-4]}
  # DnD as the paper trains it: stage 1 (zero prediction) then stage 2 (the truth's prediction with p = 0.5).
  dnd_ts1: {config: paper.yaml, set: [train.stage=1, train.steps=20000, optim.lr=1.0e-4]}
  dnd_ts2: {config: paper.yaml, after: dnd_ts1, set: [train.stage=2, train.steps=20000, optim.lr=1.0e-4]}
  dnd2l_ts1: {config: paper_2l.yaml, set: [train.stage=1, train.steps=20000, optim.lr=1.0e-4]}
  dnd2l_ts2: {config: paper_2l.yaml, after: dnd2l_ts1, set: [train.stage=2, train.steps=20000, optim.lr=1.0e-4]}
  # This project's additions: the pretrained sensor, no pose in the condition, then stage 3.
  dnd_chain_ts1: {config: paper.yaml, after: sensor, set: [kitti.condition_on_pose=false, train.stage=1,
                                                         train.steps=20000, optim.lr=1.0e-4]}
  dnd_chain_ts2: {config: paper.yaml, after: dnd_chain_ts1, set: [kitti.condition_on_pose=false, train.stage=2,
                                                                train.steps=20000, optim.lr=1.0e-4]}
  dnd_chain_ts3: {config: paper.yaml, after: dnd_chain_ts2, set: [kitti.condition_on_pose=false, train.stage=3,
                                                                train.steps=2000, optim.lr=1.0e-5]}
  dekf: {config: paper.yaml, after: sensor, set: [kitti.method=dekf, "train.init_from_modules=[sensor]", train.stage=3, train.steps=5000,
                                                optim.lr=1.0e-4, train.bptt_windows=16]}
  dukf: {config: paper.yaml, after: sensor, set: [kitti.method=dukf, "train.init_from_modules=[sensor]", train.stage=3, train.steps=5000, optim.lr=1.0e-4,
                                                train.bptt_windows=16]}
  dmcukf: {config: paper.yaml, after: sensor, set: [kitti.method=dmcukf, "train.init_from_modules=[sensor]", train.stage=3, train.steps=5000,
                                                  optim.lr=1.0e-4, train.bptt_windows=16]}
  # Kloss et al. also pretrain the dPF's learned likelihood alone; here it is not (kitti.baseline.
  # likelihood_pretrain_steps: 0): on the synthetic hard set the pretraining helped one of two validation folds
  # and hurt the other by 5.6 SE (docs/experiments.md). Set it in this run to follow their recipe.
  dpf: {config: paper.yaml, after: sensor, set: [kitti.method=dpf, "train.init_from_modules=[sensor]", kitti.baseline.learned_process=true, train.stage=3,
                                              train.steps=5000, optim.lr=1.0e-4, train.bptt_windows=16]}
  lstm_uni: {config: paper.yaml, after: sensor, set: [kitti.method=lstm_uni, "train.init_from_modules=[sensor]", train.stage=3, train.steps=5000,
                                                    optim.lr=1.0e-4, train.bptt_windows=16]}
  lstm_dy: {config: paper.yaml, after: sensor, set: [kitti.method=lstm_dy, "train.init_from_modules=[sensor]", train.stage=3, train.steps=5000,
                                                  optim.lr=1.0e-4, train.bptt_windows=16]}
  smoother_vel: {config: paper.yaml, after: sensor, set: [kitti.method=smoother, "train.init_from_modules=[sensor]", train.stage=3, train.steps=5000,
                                                       optim.lr=1.0e-4, train.bptt_windows=16]}
  smoother_pos: {config: paper.yaml, after: sensor, set: [kitti.method=smoother, "train.init_from_modules=[sensor]", kitti.baseline.smoother_loss=pos,
                                                       train.stage=3, train.steps=5000, optim.lr=1.0e-4,
                                                       train.bptt_windows=16]}
rows:
  - {name: DnD (3L), run: dnd_ts2, paper: 0.130 ± 0.011, paper_deg: 0.0534 ± 0.005}
  - {name: DnD (2L), run: dnd2l_ts2, paper: 0.142 ± 0.016, paper_deg: 0.0554 ± 0.005}
  - {name: "DnD (3L), mean of 8 samples", run: dnd_ts2, set: [diffusion.estimate_samples=8]}
  - {name: "DnD (3L), stage 0 sensor, no pose in the condition, + stage 3", run: dnd_chain_ts3}
  - {name: dUKF, run: dukf, paper: 0.180 ± 0.023, paper_deg: 0.0799 ± 0.008}
  - {name: dEKF, run: dekf, paper: 0.168 ± 0.012, paper_deg: 0.0743 ± 0.007}
  - {name: dPF-M-lrn, run: dpf, paper: 0.190 ± 0.030, paper_deg: 0.0900 ± 0.014}
  - {name: dMCUKF, run: dmcukf, paper: 0.200 ± 0.030, paper_deg: 0.0820 ± 0.013}
  - {name: LSTM (uni.), run: lstm_uni, paper: 0.757 ± 0.012 (10-frame windows), paper_deg: 0.3779 ± 0.054}
  - {name: LSTM (dy.), run: lstm_dy, paper: 0.538 ± 0.057, paper_deg: 0.0788 ± 0.008}
  - {name: "E2E Loss, Vel", run: smoother_vel, paper: 0.148 ± 0.009, paper_deg: 0.0720 ± 0.006}
  - {name: "E2E Loss, Pos", run: smoother_pos, paper: 0.146 ± 0.010, paper_deg: 0.0762 ± 0.007}
  - {name: Sensor alone, run: sensor, filter: sensor}
