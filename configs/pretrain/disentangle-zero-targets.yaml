# Tab. 4 '+Zero targets': zero offsets and uniform Softmaps on Q_unobs.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/disentangle-zero-targets.yaml --set data.dataroot=... 
ssl: {method: ghostpoint, variant: zero_targets}
