# The paper's "2L" ablation: the U-Net with two levels [64, 128] (horizon 2), otherwise as paper.yaml.
extends: paper.yaml
name: kitti-paper-2l
kitti:
  crossval: {run_dir: runs/kitti-paper-2l}
model:
  unet: {down_dims: [64, 128]}
diffusion: {horizon: 2}
