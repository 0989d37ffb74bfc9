# Appendix Fig. sensitivity: dilation kernel ks = 9.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ks-9.yaml --set data.dataroot=... 
ssl: {neighbourhood: {ks: 9}}
