# Appendix Tab. subsample ratio 0.8.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/subsample-0.8.yaml --set data.dataroot=... 
ssl: {neighbourhood: {unobs_ratio: 0.8}}
