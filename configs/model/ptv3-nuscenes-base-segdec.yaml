# Pointcept's semseg-pt-v3m1-0-base architecture (encoder-decoder, per-point 64-channel output), for
# comparisons with Pointcept; 46,162,272 parameters with our 5 input channels (46,158,272 with 4).
mode: {type: encoder-decoder}
