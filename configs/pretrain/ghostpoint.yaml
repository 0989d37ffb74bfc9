# Tab. 2 GhostPoint row: every paper default.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ghostpoint.yaml --set data.dataroot=... 
ssl: {method: ghostpoint}
