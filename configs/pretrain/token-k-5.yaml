# Appendix Fig. sensitivity: token initialisation k = 5.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/token-k-5.yaml --set data.dataroot=... 
ssl: {token_init: {type: knn, k: 5}}
