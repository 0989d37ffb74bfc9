# Tab. 3 '+Predictor (one-stage warmup)'.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ablation-predictor-one-stage.yaml --set data.dataroot=... 
ssl: {method: ghostpoint, warmup: one_stage}
