# Fig. depth/init: 1 predictor blocks, k-NN token initialisation.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/depth-1-knn.yaml --set data.dataroot=... 
ssl: {predictor: {depth: 1}}
