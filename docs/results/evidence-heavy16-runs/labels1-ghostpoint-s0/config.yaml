seed: 0
device: auto
threads: 2
model:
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
  range:
  - -51.2
  - -51.2
  - -5.0
  - 51.2
  - 51.2
  - 3.0
  bev_cell: 0.8
  bev_channels: 64
  backbone:
    layer_nums:
    - 1
    - 1
    layer_strides:
    - 1
    - 2
    num_filters:
    - 64
    - 128
    upsample_strides:
    - 1
    - 2
    num_upsample_filters:
    - 64
    - 64
  head:
    groups:
    - classes:
      - car
    - classes:
      - truck
      - construction_vehicle
    - classes:
      - bus
      - trailer
    - classes:
      - barrier
    - classes:
      - motorcycle
      - bicycle
    - classes:
      - pedestrian
      - traffic_cone
    share_conv: 64
    head_conv: 32
    num_conv: 1
    with_velocity: true
    gaussian_overlap: 0.1
    min_radius: 2
    max_objs: 500
    init_bias: -2.19
    cls_weight: 1.0
    loc_weight: 0.25
    code_weights:
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    - 0.2
    - 0.2
  decode:
    top_k: 500
    score_threshold: 0.1
    post_center_range:
    - -61.2
    - -61.2
    - -10.0
    - 61.2
    - 61.2
    - 10.0
    max_pool_peaks: false
    nms:
      type: rotated
      iou_threshold: 0.2
      pre_max: 1000
      post_max: 83
train:
  type: nuscenes
  dataroot: data/evidence-heavy16
  version: v1.0-evidence
  split: train
  sweeps: 1
  point_labels: false
val:
  type: nuscenes
  dataroot: data/evidence-heavy16
  version: v1.0-evidence
  split: val
  sweeps: 1
  point_labels: false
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
  max_angle: 0.7853981633974483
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
gt_sampling:
  sample_groups:
    car: 2
    truck: 3
    bus: 4
    trailer: 6
    construction_vehicle: 7
    pedestrian: 2
    motorcycle: 6
    bicycle: 6
    traffic_cone: 2
    barrier: 2
  min_points: 5
  p: 1.0
cbgs: false
optim:
  lr: 0.002
  warmup: 0.4
  adamw:
    beta1: 0.9
    beta2: 0.999
    eps: 1e-8
    weight_decay: 0.01
  grad_clip: 10.0
  epochs: 20
  max_steps: 400
  accum_steps: 1
  encoder_lr_scale: 1.0
label_fraction: 0.01
val_every: 0
checkpoint_every: 100
nuscenes_eval: null
stop_after: null
extent:
  cell: 0.4
  channels: 32
  hidden_convs: 2
dist:
  timeout_s: 1800
  check_every: 100
  bucket_mb: 25.0
  sync_bn: false
  sync_marginals: true
  overlap_grads: true
