# Tab. 2 PointINS row as published (λ = 0.25, PointINS' value): DOS' same- and cross-view terms
# (½ each) and offsets on both, switched on after the first 10 % with no detached stage.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/pointins.yaml --set data.dataroot=... 
ssl: {method: pointins}
