# Tab. 4 '+Swap masked → hallucinated': |Q_mask| loss voxels from Q_mask ∪ Q_unobs.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/disentangle-swap.yaml --set data.dataroot=... 
ssl: {method: ghostpoint, variant: swap}
