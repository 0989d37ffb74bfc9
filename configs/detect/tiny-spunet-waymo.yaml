# CenterPoint on the sparse CNN for Waymo (one head: vehicle, pedestrian, cyclist; no velocity; loc
# weight 2), synthetic Waymo segments (`ghostpoint synth --format waymo`), CPU budget: OpenPCDet's
# Waymo voxels (0.1 × 0.1 × 0.15 m over [-75.2, 75.2]² × [-2, 4]), so the CNN's stride-8 output is
# a 0.8 m, 188 × 188 BEV grid; everything after the encoder as configs/detect/tiny-waymo.yaml.
# The detection config of scripts/cnn-table (the paper's CNN table).
seed: 0
device: auto
model:
  encoder:
    type: spunet
    voxel_size: [0.1, 0.1, 0.15]
    point_cloud_range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
    max_points_per_voxel: 5
    max_voxels: 150000
  range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
  bev_cell: 0.8
  backbone:
    layer_nums: [1, 1]
    layer_strides: [1, 2]
    num_filters: [64, 128]
    upsample_strides: [1, 2]
    num_upsample_filters: [64, 64]
  head:
    groups: [{classes: [TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST]}]
    with_velocity: false
    min_radius: 1
    loc_weight: 2.0
    code_weights: [1, 1, 1, 1, 1, 1, 1, 1]
    share_conv: 64
    head_conv: 32
    num_conv: 1
  decode:
    post_center_range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
    nms: {type: rotated, iou_threshold: 0.7, pre_max: 4096, post_max: 500}
train: {type: waymo, root: data/synth-waymo/training, sweeps: 1, every: 1}
val: {type: waymo, root: data/synth-waymo/validation, sweeps: 1, every: 1}
augments:
  - {type: flip, p: 0.5}
  - {type: rotate_z, max_angle: 0.7853981633974483, p: 1.0}
  - {type: scale, min: 0.95, max: 1.05}
  - {type: range_filter, min: [-75.2, -75.2, -2.0], max: [75.2, 75.2, 4.0]}
loader: {batch_size: 2, workers: 2, prefetch: 2}
optim:
  lr: 2.0e-3
  epochs: 30
checkpoint_every: 100
