# Tab. 3 '+Predictor (no warmup)'.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ablation-predictor-no-warmup.yaml --set data.dataroot=... 
ssl: {method: ghostpoint, warmup: none}
