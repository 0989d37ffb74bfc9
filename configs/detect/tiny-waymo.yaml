# CenterPoint (Waymo's one head: vehicle, pedestrian, cyclist; no velocity; loc weight 2) on the tiny
# PTv3 encoder, Waymo v1 segments (`ghostpoint synth --format waymo --out data/synth-waymo`), CPU budget.
seed: 0
device: auto
model:
  encoder:
    enc_depths: [1, 1, 1, 1, 1]
    enc_channels: [16, 32, 64, 128, 256]
    enc_num_head: [1, 2, 4, 8, 16]
    enc_patch_size: [64, 64, 64, 64, 64]
    drop_path: 0.1
    mode: {type: encoder-only, up_cast_level: 2}
  range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
  bev_cell: 0.8
  bev_channels: 64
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
