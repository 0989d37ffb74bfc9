# Fig. depth/init: 4 predictor blocks, mask-token initialisation.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/depth-4-mask-token.yaml --set data.dataroot=... 
ssl: {predictor: {depth: 4}, token_init: {type: mask_token}}
