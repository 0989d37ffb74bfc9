# The evidence protocol's segmentation linear probe (issue 15): the frozen tiny PTv3 of
# configs/evidence/pretrain.yaml, a linear head over lidarseg's 16 classes trained on the pinned
# world's train split and scored on all of its val split with `eval lidarseg`. The same head, steps
# and seed for every encoder.
seed: 0
device: auto
threads: 2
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
  dataroot: data/evidence-heavy16
  version: v1.0-evidence
  split: train
  sweeps: 1
  point_labels: true
val:
  type: nuscenes
  dataroot: data/evidence-heavy16
  version: v1.0-evidence
  split: val
  sweeps: 1
  point_labels: true
loader: {batch_size: 2, workers: 2, prefetch: 2}
optim:
  max_steps: 400
checkpoint_every: 100
