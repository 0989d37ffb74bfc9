# Semantic segmentation linear probe (`probe --task semseg`) on the tiny PTv3 encoder of
# configs/pretrain/tiny-*.yaml, synthetic mini world, CPU budget. Only what differs from SegConfig's
# defaults is written here. `head: {type: decoder, hidden: 128}` is the lightweight-decoder probe.
seed: 0
device: auto
encoder:
  enc_depths: [1, 1, 1, 1, 1]
  enc_channels: [16, 32, 64, 128, 256]
  enc_num_head: [1, 2, 4, 8, 16]
  enc_patch_size: [64, 64, 64, 64, 64]
  drop_path: 0.1
  mode: {type: encoder-only, up_cast_level: 2}
head: {type: linear}
train:
  type: nuscenes
  dataroot: data/synth-mini
  version: v1.0-mini
  split: mini_train
  sweeps: 1
  point_labels: true
val:
  type: nuscenes
  dataroot: data/synth-mini
  version: v1.0-mini
  split: mini_val
  sweeps: 1
  point_labels: true
loader: {batch_size: 2, workers: 2, prefetch: 2}
optim:
  max_steps: 400
checkpoint_every: 100
