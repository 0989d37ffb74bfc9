# Deviation row: offset targets on Q_unobs PIT-normalised per scene (LogNormal(1.4, 0.8), like the
# encoder-level targets) instead of the teacher predictor's raw offsets (paper §3.3, the default).
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/unobs-offset-pit.yaml --set data.dataroot=...
ssl: {method: ghostpoint, unobs_offset_target: pit}
