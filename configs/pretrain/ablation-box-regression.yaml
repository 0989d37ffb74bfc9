# Tab. 3 grey '+Box Regression': the full GhostPoint (two-stage warm-up) plus box fitting and the box
# regression head of 'PointINS + Box Reg.' (λ_box, β and the head width are [assumed], see
# BoxRegressionConfig). Every other value is the paper's default (PretrainConfig / SslConfig); point
# it at data with
#   ghostpoint pretrain --config configs/pretrain/ablation-box-regression.yaml --set data.dataroot=...
ssl: {method: ghostpoint, box_regression: {}}
