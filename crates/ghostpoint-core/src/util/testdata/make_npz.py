"""Write the .npz files `util::npz`'s tests read, with NumPy itself (as users' panoptic submissions are made):

  compressed_u16.npz  np.savez_compressed(data=uint16 [0, 1, ..., 17999 step 7] + 4001)
  stored_u16.npz      np.savez(data=the same)
  int32.npz           np.savez_compressed(data=the same as int32): a dtype the panoptic layout refuses

Run: python make_npz.py (numpy only).
"""
import numpy as np

v = (np.arange(0, 18000, 7) + 4001).astype(np.uint16)
np.savez_compressed("compressed_u16.npz", data=v)
np.savez("stored_u16.npz", data=v)
np.savez_compressed("int32.npz", data=v.astype(np.int32))
