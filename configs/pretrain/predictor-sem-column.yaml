# Deviation row: the predictor-level semantic loss in DOS' column (softmap over voxels) form over
# Q \ Q_vis instead of the paper's per-voxel KL over prototypes (Eq. sem, the default `row`).
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/predictor-sem-column.yaml --set data.dataroot=...
ssl: {method: ghostpoint, predictor_sem_loss: column}
