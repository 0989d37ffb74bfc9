# Appendix Fig. sensitivity: dilation kernel ks = 7.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ks-7.yaml --set data.dataroot=... 
ssl: {neighbourhood: {ks: 7}}
