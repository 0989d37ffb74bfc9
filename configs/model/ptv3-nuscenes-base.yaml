# PTv3 backbone for GhostPoint pretraining / probing / fine-tuning on nuScenes (spec A8, ssl §1.1-1.2):
# Pointcept PT-v3m1 base sizes (the defaults), 5 input channels [x, y, z, intensity/255, dt],
# encoder-only with up-cast to level 2 (0.2 m voxels, 512+256+128 = 896 channels).
# Only values that differ from the defaults belong here; the defaults are Ptv3Config::default().
mode: {type: encoder-only, up_cast_level: 2}
