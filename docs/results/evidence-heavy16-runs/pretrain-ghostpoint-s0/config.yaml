seed: 0
device: auto
model:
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
cnn: null
ssl:
  method: ghostpoint
  variant: full
  mask_ratio: 0.6
  mask_size: 1.0
  prototypes: 128
  head_hidden: 256
  head_embed: 64
  offset_hidden: 64
  tau_teacher: 0.035
  tau_student: 0.05
  zipf_alpha: 1.3
  sinkhorn_iters: 3
  lambda: null
  warmup: two_stage
  warmup_geo: 0.1
  warmup_predictor: 0.1
  branches: null
  cross_view: null
  cross_view_radius: 0.4
  pit_mu: 1.4
  pit_sigma: 0.8
  cluster:
    kmeans: true
    kmeans_k: 20
    kmeans_iters: 10
    knn: 20
    radius: 5.0
    min_size: 10
  ground:
    cell: 2.0
    percentile: 0.05
    margin: 0.25
  neighbourhood:
    ks: 5
    unobs_ratio: 0.5
    max_q: 2048
    sampling: ring_priority
  token_init:
    type: knn
    k: 3
  predictor:
    depth: 2
    channels: 64
    heads: 4
    patch: 64
  unobs_offset_target: raw
  predictor_sem_loss: row
  ema_base: 0.994
  drop_path_student: 0.1
  drop_path_teacher: 0.0
  box_regression: null
data:
  type: nuscenes
  dataroot: data/evidence-heavy16
  version: v1.0-evidence
  split: train
  sweeps: 1
  point_labels: true
loader:
  batch_size: 1
  workers: 2
  prefetch: 2
  shuffle: true
  drop_last: false
  on_bad_scan: error
  max_points: 2000000
  max_boxes: 2000
augments:
- type: rotate_z
  max_angle: 3.141592653589793
  p: 0.5
- type: scale
  min: 0.9
  max: 1.1
- type: flip
  p: 0.5
- type: jitter
  sigma: 0.005
  clip: 0.02
optim:
  lr: 0.001
  warmup: 0.05
  adamw:
    beta1: 0.9
    beta2: 0.999
    eps: 1e-8
    weight_decay: 0.04
  grad_clip: 3.0
  epochs: 100
  max_steps: 1600
  accum_steps: 1
  encoder_lr_scale: 1.0
checkpoint_every: 100
threads: 2
measure_hallucination: true
dump_every: 0
dist:
  timeout_s: 1800
  check_every: 100
  bucket_mb: 25.0
  sync_bn: false
  sync_marginals: true
  overlap_grads: true
