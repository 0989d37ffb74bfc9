# Tab. 3 '+Predictor (two-stage warmup)' = full GhostPoint.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ablation-predictor-two-stage.yaml --set data.dataroot=... 
ssl: {method: ghostpoint, warmup: two_stage}
