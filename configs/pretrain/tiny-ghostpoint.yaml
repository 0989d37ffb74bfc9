# GhostPoint on the synthetic mini world with the tiny PTv3 (CPU demo / tests). Only what differs
# from the paper defaults (SslConfig / OptimConfig) is written here.
seed: 0
device: auto
model:
  enc_depths: [1, 1, 1, 1, 1]
  enc_channels: [16, 32, 64, 128, 256]
  enc_num_head: [1, 2, 4, 8, 16]
  enc_patch_size: [64, 64, 64, 64, 64]
  drop_path: 0.1
  mode: {type: encoder-only, up_cast_level: 2}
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
