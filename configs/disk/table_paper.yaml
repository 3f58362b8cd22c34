# The paper's disk table (Table II) with the paper's data and networks (configs/disk/paper.yaml; a GPU job):
# `dnd generate-disks configs/disk/table_paper.yaml && dnd table configs/disk/table_paper.yaml`.
# Budgets: every DnD and VinT chain trains 200000 + 200000 teacher-forcing steps (400 epochs each, as the
# reference) and 50000 BPTT steps; VinT (w.o. pred) trains its sensor for the same 400000 steps; the Piecewise
# KF fits R and Q on that sensor (val and train splits; paper.yaml has no val split, so every run of the table
# has 100 validation sequences, table.set), the Backprop KF, LSTM and Transformer start from that sensor and train 50000 steps
# end to end by BPTT over 8 windows of 32 steps.
table: {name: disk table (paper preset), run_dir: runs/disk-paper-table, data: paper_table.yaml, parallel: 1,
        set: [disk.generator.validation_sequences=100]}
runs:
  ts1: {config: paper.yaml}
  ts2: {config: paper_ts2.yaml, after: ts1}
  10s: {config: paper_10s.yaml, after: ts2}
  5s_ts1: {config: paper.yaml, set: [diffusion.num_steps=5]}
  5s_ts2: {config: paper_ts2.yaml, after: 5s_ts1, set: [diffusion.num_steps=5]}
  5s: {config: paper_10s.yaml, after: 5s_ts2, set: [diffusion.num_steps=5]}
  nopred_ts1: {config: paper.yaml, set: [disk.use_prediction=false, model.vint.context_size=3]}
  nopred_ts2: {config: paper_ts2.yaml, after: nopred_ts1, set: [disk.use_prediction=false, model.vint.context_size=3]}
  nopred: {config: paper_10s.yaml, after: nopred_ts2, set: [disk.use_prediction=false, model.vint.context_size=3]}
  vint_ts1: {config: paper.yaml, set: [disk.method=vint]}
  vint: {config: paper_ts2.yaml, after: vint_ts1, set: [disk.method=vint]}
  vint_wo_pred: {config: paper.yaml,
                 set: [disk.method=vint, disk.use_prediction=false, model.vint.context_size=3, train.steps=400000]}
  piecewise_kf: {config: paper.yaml, after: vint_wo_pred,
                 set: [disk.method=piecewise_kf, disk.use_prediction=false, model.vint.context_size=3,
                       train.steps=0, train.init_from_weights=ema]}
  backprop_kf: {config: paper_baseline_bptt.yaml, after: vint_wo_pred, set: [disk.method=backprop_kf]}
  lstm: {config: paper_baseline_bptt.yaml, after: vint_wo_pred, set: [disk.method=lstm]}
  transformer: {config: paper_baseline_bptt.yaml, after: vint_wo_pred, set: [disk.method=transformer]}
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
