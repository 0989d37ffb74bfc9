# CenterPoint on its own backbone, the sparse CNN (OpenPCDet's VoxelResBackBone8x, widths 16–128),
# synthetic mini world, CPU budget: 0.1 × 0.1 × 0.2 m voxels over [-51.2, 51.2]² × [-5, 3], so the
# CNN's stride-8 output is the tiny PTv3 detector's 0.8 m, 128 × 128 BEV grid and everything after
# the encoder matches configs/detect/tiny.yaml. Only what differs from DetectConfig's defaults is here.
seed: 0
device: auto
model:
  encoder:
    type: spunet
    voxel_size: [0.1, 0.1, 0.2]
    point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
    max_points_per_voxel: 10
    max_voxels: 160000
  bev_cell: 0.8
  backbone:
    layer_nums: [1, 1]
    layer_strides: [1, 2]
    num_filters: [64, 128]
    upsample_strides: [1, 2]
    num_upsample_filters: [64, 64]
  # One conv per head branch (CenterPoint: a hidden 3×3 conv + the output conv): the 36 hidden convs
  # at 128 × 128 cost 3× the rest of the BEV network on a CPU.
  head: {share_conv: 64, head_conv: 32, num_conv: 1}
train:
  type: nuscenes
  dataroot: data/synth-mini
  version: v1.0-mini
  split: mini_train
  sweeps: 1
  point_labels: false
val:
  type: nuscenes
  dataroot: data/synth-mini
  version: v1.0-mini
  split: mini_val
  sweeps: 1
  point_labels: false
gt_sampling: {}
loader: {batch_size: 2, workers: 2, prefetch: 2}
optim:
  lr: 2.0e-3
  epochs: 20
  max_steps: 400  # 8.3 epochs of the 96 mini_train keyframes at batch 2
checkpoint_every: 100
val_every: 100
