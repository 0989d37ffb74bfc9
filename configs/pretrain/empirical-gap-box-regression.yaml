# Tab. 1 'PointINS + Box Reg.' (after PSA): PointINS (λ = 0.25) plus an oriented box fitted to each
# pseudo-instance and a per-voxel box regression head (λ_box, β and the head width are [assumed],
# see BoxRegressionConfig). Every other value is the paper's default (PretrainConfig / SslConfig);
# point it at data with
#   ghostpoint pretrain --config configs/pretrain/empirical-gap-box-regression.yaml --set data.dataroot=...
ssl: {method: pointins, box_regression: {}}
