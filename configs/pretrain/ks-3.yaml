# Appendix Fig. sensitivity: dilation kernel ks = 3.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ks-3.yaml --set data.dataroot=... 
ssl: {neighbourhood: {ks: 3}}
