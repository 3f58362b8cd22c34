# The "2L" ablation of hard_cpu.yaml: the U-Net with two levels [64, 128] (horizon 2).
extends: hard_cpu.yaml
name: kitti-hard-cpu-2l
kitti:
  crossval: {run_dir: runs/kitti-hard-cpu-2l}
model:
  unet: {down_dims: [64, 128]}
diffusion: {horizon: 2}
train: {run_dir: runs/kitti-hard-cpu-2l/single}
