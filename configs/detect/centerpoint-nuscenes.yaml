# CenterPoint as published on nuScenes, on its own backbone: OpenPCDet's
# cbgs_voxel0075_res3d_centerpoint.yaml (VoxelResBackBone8x at 0.075 × 0.075 × 0.2 m over
# [-54, 54]² × [-5, 3], 10 sweeps, stride-8 BEV of 180 × 180 cells of 0.6 m, SECOND [5, 5] × [128, 256]
# 2D backbone, the six-group CenterHead, CBGS, GT sampling). Full scale: a GPU job. Point
# `train` / `val` at a nuScenes tree (`--set train.dataroot=… --set val.dataroot=…`); the encoder of
# `ghostpoint distill` (OpenPCDet names) loads with `--encoder`.
model:
  encoder:
    type: spunet
    voxel_size: [0.075, 0.075, 0.2]
    point_cloud_range: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]
    max_points_per_voxel: 10
    max_voxels: 160000
  range: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]
  bev_cell: 0.6
train:
  type: nuscenes
  dataroot: data/nuscenes
  version: v1.0-trainval
  split: train
  sweeps: 10
val:
  type: nuscenes
  dataroot: data/nuscenes
  version: v1.0-trainval
  split: val
  sweeps: 10
augments:
  - {type: flip, p: 0.5}
  - {type: rotate_z, max_angle: 0.785398, p: 1.0}
  - {type: scale, min: 0.9, max: 1.1}
  - {type: range_filter, min: [-54.0, -54.0, -5.0], max: [54.0, 54.0, 3.0]}
gt_sampling: {}
cbgs: true
