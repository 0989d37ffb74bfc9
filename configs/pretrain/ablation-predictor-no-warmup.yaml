# Tab. 3 '+Predictor (no warmup)': the predictor and its losses from step 0, end to end; PointINS'
# parts (the offsets on V^vis) keep PointINS' schedule, on after the first 10 % (our reading of the
# row, which adds the predictor to PointINS [assumed]; `ssl.branches` sets other schedules).
# Every other value is the paper's default (PretrainConfig / SslConfig); point it at data with
#   ghostpoint pretrain --config configs/pretrain/ablation-predictor-no-warmup.yaml --set data.dataroot=...
ssl: {method: ghostpoint, warmup: none}
