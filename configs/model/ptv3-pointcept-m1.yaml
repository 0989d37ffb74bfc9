# Pointcept's released PT-v3m1 (semseg-pt-v3m1-0-base, nuScenes) with its quirks, for loading
# Pointcept / Sonata checkpoints and reproducing their outputs (docs/ARCHITECTURE.md, "PTv3 against
# Pointcept PT-v3m1"); equals the `pointcept-m1` preset.
mode: {type: encoder-decoder}
in_channels: 4
unpool_cpe_input: skip-only
shuffle_pooled_orders: true
