# Tab. 2 DOS row, as published: same-view and cross-view Softmap terms, ½ each.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/dos.yaml --set data.dataroot=... 
ssl: {method: dos}
