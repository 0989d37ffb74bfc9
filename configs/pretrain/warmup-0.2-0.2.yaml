# Appendix Tab. warmup ratio (0.2, 0.2).
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/warmup-0.2-0.2.yaml --set data.dataroot=... 
ssl: {warmup_geo: 0.2, warmup_predictor: 0.2}
