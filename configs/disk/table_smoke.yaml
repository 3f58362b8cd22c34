# Every row of the paper's disk table on the smoke preset, with the protocol of the cpu table in small: every
# run that trains searches the same 2-point grid of learning rates at half its steps on seed 0 (chosen on val),
# then trains at the chosen point on seeds 0 and 1; the claims are the paper's orderings. Seconds per run, to
# try the pipeline. `dnd generate-disks configs/disk/table_smoke.yaml --overwrite` writes its data first.
table: {name: disk table (smoke), run_dir: runs/disk-smoke-table, data: smoke_table.yaml, parallel: 1,
        seeds: [0, 1], grid_points: 2, grid_fraction: 0.5, belief_samples: 8}
runs:
  ts1: {config: smoke_table.yaml, grid: &lr [[optim.lr=1.0e-3], [optim.lr=3.0e-4]]}
  ts2: {config: smoke_table.yaml, after: ts1, set: [train.stage=2], grid: *lr}
  10s: {config: smoke_table.yaml, after: ts2, set: [train.stage=3], grid: *lr}
  5s_ts1: {config: smoke_table.yaml, set: [diffusion.num_steps=2], grid: *lr}
  5s_ts2: {config: smoke_table.yaml, after: 5s_ts1, set: [diffusion.num_steps=2, train.stage=2], grid: *lr}
  5s: {config: smoke_table.yaml, after: 5s_ts2, set: [diffusion.num_steps=2, train.stage=3], grid: *lr}
  nopred_ts1: {config: smoke_table.yaml, set: [disk.use_prediction=false, model.vint.context_size=3], grid: *lr}
  nopred_ts2: {config: smoke_table.yaml, after: nopred_ts1,
               set: [disk.use_prediction=false, model.vint.context_size=3, train.stage=2], grid: *lr}
  nopred: {config: smoke_table.yaml, after: nopred_ts2,
           set: [disk.use_prediction=false, model.vint.context_size=3, train.stage=3], grid: *lr}
  vint_ts1: {config: smoke_table.yaml, set: [disk.method=vint], grid: *lr}
  vint: {config: smoke_table.yaml, after: vint_ts1, set: [disk.method=vint, train.stage=2], grid: *lr}
  vint_wo_pred: {config: smoke_table.yaml, set: [disk.method=vint, disk.use_prediction=false, model.vint.context_size=3], grid: *lr}
  piecewise_kf: {config: smoke_table.yaml,
                 set: [disk.method=piecewise_kf, disk.use_prediction=false, model.vint.context_size=3], grid: *lr}
  backprop_kf_sensor: {config: smoke_table.yaml,
                       set: [disk.method=backprop_kf, disk.use_prediction=false, model.vint.context_size=3], grid: *lr}
  backprop_kf: {config: smoke_table.yaml, after: backprop_kf_sensor,
                set: [disk.method=backprop_kf, disk.use_prediction=false, model.vint.context_size=3, train.stage=3], grid: *lr}
  lstm: {config: smoke_table.yaml,
         set: [disk.method=lstm, disk.use_prediction=false, model.vint.context_size=3, train.stage=3], grid: *lr}
  transformer: {config: smoke_table.yaml,
                set: [disk.method=transformer, disk.use_prediction=false, model.vint.context_size=3, train.stage=3], grid: *lr}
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
