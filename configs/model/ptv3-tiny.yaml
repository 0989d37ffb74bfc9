# Tiny PTv3 for tests and CPU demos (Ptv3Config::tiny(), encoder-only up-cast level 2: 64+128+256 = 448 channels).
enc_depths: [1, 1, 1, 1, 1]
enc_channels: [16, 32, 64, 128, 256]
enc_num_head: [1, 2, 4, 8, 16]
enc_patch_size: [64, 64, 64, 64, 64]
dec_depths: [1, 1, 1, 1]
dec_channels: [32, 32, 64, 128]
dec_num_head: [2, 2, 4, 8]
dec_patch_size: [64, 64, 64, 64]
drop_path: 0.1
mode: {type: encoder-only, up_cast_level: 2}
