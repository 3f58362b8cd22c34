# The KITTI table (Table III) on the hard synthetic set (hard_cpu.yaml: pixel noise, flicker, dropped frames and
# occluders, each lasting one frame), on which the dEKF is below the sensor alone on the validation sequences
# of folds 0, 3 and 6 (README, "What the synthetic sets can and cannot show"), all 10 folds: table_cpu.yaml's
# runs, grids, seeds, rows and claims, every run on the hard set (its protocol and cost are stated there).
# `dnd generate-kitti configs/kitti/hard_cpu.yaml && dnd table configs/kitti/table_hard_cpu.yaml`
extends: table_cpu.yaml
configs: {cpu.yaml: hard_cpu.yaml, cpu_2l.yaml: hard_cpu_2l.yaml}
table: {name: KITTI table (hard synthetic set), run_dir: runs/kitti-hard-table, data: hard_cpu.yaml}
