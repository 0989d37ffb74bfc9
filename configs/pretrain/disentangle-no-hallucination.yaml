# Tab. 4 '+No hallucination': predictor loss on Q_mask only.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/disentangle-no-hallucination.yaml --set data.dataroot=... 
ssl: {method: ghostpoint, variant: no_hallucination}
