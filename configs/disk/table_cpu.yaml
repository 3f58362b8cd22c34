# The paper's disk table (Table II) on the cpu preset (64x64 frames, small-CNN ViNT; configs/disk/cpu.yaml):
# `dnd generate-disks configs/disk/table_cpu.yaml && dnd table configs/disk/table_cpu.yaml --parallel 2`.
# Budgets: every DnD and VinT chain trains 1500 + 9000 teacher-forcing steps (stage 3: 200 at lr 1e-5);
# VinT (w.o. pred) trains its sensor for the same 10500 steps; the Piecewise KF fits R and Q on that sensor
# (val and train splits), the Backprop KF, LSTM and Transformer start from that sensor (its encoder and its
# position head) and train 3000 steps end to end by BPTT over 4 windows per step: the Backprop KF's of 32 steps,
# the sequence models' whole trajectories (94 steps), as they are run.
# Protocol (experiments/table_runs.h): every run that trains searches the same 3-point grid (its learning rate
# at half, once and twice its preset value) at a fifth of its steps on seed 0; the point with the lowest val
# RMSE is chosen; then the run trains at that point at its full budget on seeds 0, 1 and 2, each from the same
# seed's run it starts from. Test is evaluated only for those, once per seed. The Piecewise KF trains nothing;
# its grid is over its innovation gate, each point a fit on seed 0's sensor.
# Cost on a 2-core machine (--parallel 2, one thread per run): the grid adds 3 x 0.2 = 0.6 of a run and the
# seeds 3, i.e. 3.6 times the single-seed table's 4.7 h of run time at one thread (5.3 h with the sequence
# models' whole-trajectory windows, 3 times their 32-step cost), about 9.5 h of wall time, plus about 1.5 h
# of evaluations (every grid point on val, every row and seed on val and test): about 11 h.
# The table is resumable: a stopped `dnd table` continues with the unfinished jobs, and every finished job,
# grid score and choice is kept. Each row's evaluation of a seed is recorded as soon as its run finishes, so
# on a machine that is lost every few hours the table continues from the files that
# `dnd table configs/disk/table_cpu.yaml --progress-files` lists (carried over without checkpoints): what is
# lost is the runs in progress and the finished runs that a still-needed run starts from (ts1 and ts2 of a
# seed whose 10s is unfinished), which are trained again, bit for bit. A stage-2 run (9000 steps) takes about
# an hour at one thread, so a session of at least three hours finishes at least one chain per process.
table: {name: disk table (cpu preset), run_dir: runs/disk-cpu-table, data: cpu.yaml, parallel: 2,
        seeds: [0, 1, 2], grid_points: 3, grid_fraction: 0.2, belief_samples: 16}
runs:
  ts1: {config: cpu.yaml, grid: &lr [[optim.lr=2.5e-4], [optim.lr=5.0e-4], [optim.lr=1.0e-3]]}
  ts2: {config: cpu_ts2.yaml, after: ts1, grid: *lr}
  10s: {config: cpu_10s.yaml, after: ts2, grid: &lr3 [[optim.lr=5.0e-6], [optim.lr=1.0e-5], [optim.lr=2.0e-5]]}
  5s_ts1: {config: cpu_5s_ts1.yaml, grid: *lr}
  5s_ts2: {config: cpu_5s_ts2.yaml, after: 5s_ts1, grid: *lr}
  5s: {config: cpu_5s.yaml, after: 5s_ts2, grid: *lr3}
  nopred_ts1: {config: cpu.yaml, set: [disk.use_prediction=false, model.vint.context_size=3], grid: *lr}
  nopred_ts2: {config: cpu_ts2.yaml, after: nopred_ts1, set: [disk.use_prediction=false, model.vint.context_size=3],
               grid: *lr}
  nopred: {config: cpu_10s.yaml, after: nopred_ts2, set: [disk.use_prediction=false, model.vint.context_size=3],
           grid: *lr3}
  vint_ts1: {config: cpu.yaml, set: [disk.method=vint], grid: *lr}
  vint: {config: cpu_ts2.yaml, after: vint_ts1, set: [disk.method=vint], grid: *lr}
  vint_wo_pred: {config: cpu.yaml,
                 set: [disk.method=vint, disk.use_prediction=false, model.vint.context_size=3, train.steps=10500],
                 grid: *lr}
  # The baselines' defects fixed as docs/experiments.md measured on val: the Piecewise KF's R from visible
  # frames, its velocity started as every filter's (from the sequence's), occluded frames' distractor readings
  # gated out (its grid: the gate); the end-to-end baselines start from the sensor's own head
  # (disk.baseline.sensor_head), the Backprop KF's Q from the training residuals (0.75 px, the velocity
  # constant) with its own rate, the sequence models trained on whole trajectories as they are run.
  piecewise_kf: {config: cpu.yaml, after: vint_wo_pred,
                 set: [disk.method=piecewise_kf, disk.use_prediction=false, model.vint.context_size=3,
                       train.steps=0, train.init_from_weights=ema, disk.baseline.pkf_fit_visible_only=true,
                       disk.baseline.kf_initial_velocity_std=0.01],
                 grid: [[disk.baseline.kf_gate=4.0], [disk.baseline.kf_gate=6.0], [disk.baseline.kf_gate=9.21]]}
  backprop_kf: {config: cpu_baseline_bptt.yaml, after: vint_wo_pred,
                set: [disk.method=backprop_kf, disk.baseline.sensor_head=true,
                      "train.init_from_modules=[vision_encoder, output_layer]", disk.baseline.kf_process_std=0.75,
                      disk.baseline.kf_process_velocity_std=0.01, disk.baseline.kf_initial_velocity_std=0.01,
                      "optim.lr_scales=[process_noise_log_std=20]"],
                grid: &lr_baseline [[optim.lr=1.0e-4], [optim.lr=2.0e-4], [optim.lr=4.0e-4]]}
  lstm: {config: cpu_baseline_bptt.yaml, after: vint_wo_pred,
         set: [disk.method=lstm, disk.baseline.sensor_head=true, "train.init_from_modules=[vision_encoder, output_layer]",
               train.bptt_window=100],
         grid: *lr_baseline}
  transformer: {config: cpu_baseline_bptt.yaml, after: vint_wo_pred,
                set: [disk.method=transformer, disk.baseline.sensor_head=true,
                      "train.init_from_modules=[vision_encoder, output_layer]", train.bptt_window=100],
                grid: *lr_baseline}
rows:
  - {name: DnD (5s), run: 5s, paper: 0.715 ± 0.048}
  - {name: DnD (10s), run: 10s, paper: 0.678 ± 0.050}
  - {name: DnD (no pred), run: nopred, paper: 0.855 ± 0.064}
  - {name: DnD (10s with gt), run: 10s, set: [disk.eval_prior_from_truth=true], paper: 0.515 ± 0.039}
  - {name: DnD (ts1), run: ts1, paper: 1.407 ± 0.072}
  - {name: DnD (ts2), run: ts2, paper: 0.712 ± 0.051}
  - {name: VinT, run: vint, paper: 1.452 ± 0.090}
  - {name: VinT (w.o. pred), run: vint_wo_pred, paper: 1.543 ± 0.122}
  - {name: Piecewise KF, run: piecewise_kf, paper: 1.483 ± 0.102}
  - {name: Backprop KF, run: backprop_kf, paper: 1.217 ± 0.094}
  - {name: LSTM, run: lstm, paper: 1.028 ± 0.079}
  - {name: Transformer, run: transformer, paper: 1.077 ± 0.077}
  - {name: Sensor alone, run: vint_wo_pred, filter: sensor}
claims:
  - DnD (10s) < DnD (5s)
  - DnD (ts2) < DnD (ts1)
  - DnD (10s) < DnD (no pred)
  - DnD (10s with gt) < DnD (10s)
  - VinT < VinT (w.o. pred)
  - DnD (10s) < Piecewise KF
  - DnD (10s) < Backprop KF
  - DnD (10s) < LSTM
  - DnD (10s) < Transformer
