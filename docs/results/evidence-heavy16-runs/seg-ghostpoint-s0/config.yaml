seed: 0
device: auto
threads: 2
encoder:
  grid_size: 0.05
  in_channels: 5
  orders:
  - z
  - z-trans
  - hilbert
  - hilbert-trans
  shuffle_orders: true
  stem_kernel: 5
  cpe_kernel: 3
  enc_depths:
  - 1
  - 1
  - 1
  - 1
  - 1
  enc_channels:
  - 16
  - 32
  - 64
  - 128
  - 256
  enc_num_head:
  - 1
  - 2
  - 4
  - 8
  - 16
  enc_patch_size:
  - 64
  - 64
  - 64
  - 64
  - 64
  dec_depths:
  - 2
  - 2
  - 2
  - 2
  dec_channels:
  - 64
  - 64
  - 128
  - 256
  dec_num_head:
  - 4
  - 4
  - 8
  - 16
  dec_patch_size:
  - 1024
  - 1024
  - 1024
  - 1024
  mlp_ratio: 4.0
  qkv_bias: true
  drop_path: 0.1
  mode:
    type: encoder-only
    up_cast_level: 2
  unpool_cpe_input: summed
  init: torch-default
  kmap: auto
  spconv_exec: auto
  attn_bf16: true
  autocast_bf16: false
head:
  type: linear
loss:
  ce_weight: 1.0
  lovasz_weight: 1.0
range:
- -51.2
- -51.2
- -5.0
- 51.2
- 51.2
- 3.0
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
loader:
  batch_size: 2
  workers: 2
  prefetch: 2
  shuffle: true
  drop_last: false
  on_bad_scan: error
  max_points: 2000000
  max_boxes: 2000
augments:
- type: flip
  p: 0.5
- type: rotate_z
  max_angle: 3.141592653589793
  p: 1.0
- type: scale
  min: 0.9
  max: 1.1
- type: range_filter
  min:
  - -51.2
  - -51.2
  - -5.0
  max:
  - 51.2
  - 51.2
  - 3.0
optim:
  lr: 0.002
  warmup: 0.04
  adamw:
    beta1: 0.9
    beta2: 0.999
    eps: 1e-8
    weight_decay: 0.005
  grad_clip: 10.0
  epochs: 50
  max_steps: 400
  accum_steps: 1
  encoder_lr_scale: 1.0
label_fraction: 1.0
checkpoint_every: 100
panoptic:
  offset_weight: 1.0
  radius: 0.5
  k: 16
dist:
  timeout_s: 1800
  check_every: 100
  bucket_mb: 25.0
  sync_bn: false
  sync_marginals: true
  overlap_grads: true
