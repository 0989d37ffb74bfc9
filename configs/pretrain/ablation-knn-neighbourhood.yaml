# Tab. 3 '+⋆Neighbourhood sampling': no predictor, heads on k-NN interpolated features.
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ablation-knn-neighbourhood.yaml --set data.dataroot=... 
ssl: {method: ghostpoint, variant: knn_only}
