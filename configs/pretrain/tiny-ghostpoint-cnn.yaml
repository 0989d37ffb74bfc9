# GhostPoint trained directly on CenterPoint's sparse CNN (the paper's CNN table, "Pretrain" rows),
# synthetic mini world, CPU budget: configs/pretrain/tiny-ghostpoint.yaml with `cnn` set to the CNN
# of configs/detect/tiny-spunet.yaml (0.1 × 0.1 × 0.2 m voxels over ±51.2 m). Its hypercolumns at the
# 0.2 m loss cells are the encoder features (docs/ARCHITECTURE.md, "The CNN as a pretraining
# encoder"); `model` still sets the 0.05 m input grid, the loss cell and the predictor's orders.
# encoder.safetensors holds the CNN under OpenPCDet's names:
#   ghostpoint probe --config configs/detect/tiny-spunet.yaml --encoder RUN/encoder.safetensors
seed: 0
device: auto
model:
  enc_depths: [1, 1, 1, 1, 1]
  enc_channels: [16, 32, 64, 128, 256]
  enc_num_head: [1, 2, 4, 8, 16]
  enc_patch_size: [64, 64, 64, 64, 64]
  drop_path: 0.1
  mode: {type: encoder-only, up_cast_level: 2}
cnn:
  type: spunet
  voxel_size: [0.1, 0.1, 0.2]
  point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
ssl:
  method: ghostpoint
  prototypes: 128
  head_hidden: 256
  head_embed: 64
  offset_hidden: 64
  predictor: {depth: 2, channels: 64, heads: 4, patch: 64}
  # CPU demo: |Q| ≤ 8192 a view (the paper-scale cap of 32768 makes a CPU step ~3x slower).
  neighbourhood: {max_q: 8192}
  drop_path_student: 0.1
data:
  type: nuscenes
  dataroot: data/synth-mini
  version: v1.0-mini
  split: mini_train
  sweeps: 1
loader: {batch_size: 2, workers: 2, prefetch: 2}
optim:
  epochs: 1
  max_steps: 40
checkpoint_every: 20
