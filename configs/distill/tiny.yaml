# Distil a pretrained PTv3 teacher (e.g. a configs/pretrain/tiny-ghostpoint.yaml run) into the
# sparse CNN of configs/detect/tiny-spunet.yaml, CPU budget:
#   ghostpoint distill --teacher runs/pretrain-X --config configs/distill/tiny.yaml --run-dir runs/distill-X
#   ghostpoint probe --config configs/detect/tiny-spunet.yaml --encoder runs/distill-X/encoder.safetensors
# The views, block masks and loss hyperparameters are the teacher's (its run's config.yaml); `data`
# left out means the teacher's pretraining data. Only what differs from DistillConfig's defaults is here.
seed: 0
device: auto
student:
  type: spunet
  voxel_size: [0.1, 0.1, 0.2]
  point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
loader: {batch_size: 1, workers: 2, prefetch: 2}
optim:
  lr: 1.0e-3
  epochs: 1
  max_steps: 40
checkpoint_every: 20
