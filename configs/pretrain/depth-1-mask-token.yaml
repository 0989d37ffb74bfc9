# Fig. depth/init: 1 predictor blocks, mask-token initialisation.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/depth-1-mask-token.yaml --set data.dataroot=... 
ssl: {predictor: {depth: 1}, token_init: {type: mask_token}}
