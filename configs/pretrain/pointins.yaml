# Tab. 2 PointINS row (λ = 0.25, PointINS' value).
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/pointins.yaml --set data.dataroot=... 
ssl: {method: pointins}
