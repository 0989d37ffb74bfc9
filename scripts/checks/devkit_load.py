"""Load a ghostpoint-written tree with the official nuscenes-devkit and exercise what users do with it:
NuScenes(...) with lidarseg/panoptic, multi-sweep loading through prev links, lidarseg labels,
box_velocity, get_boxes / get_sample_data, map masks. Prints one line per check; exits 1 on failure.
Usage: python devkit_load.py DATAROOT VERSION
"""
import sys
import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.splits import create_splits_scenes

root, version = sys.argv[1], sys.argv[2]
nusc = NuScenes(version=version, dataroot=root, verbose=True)
print("scenes", len(nusc.scene), "samples", len(nusc.sample), "annotations", len(nusc.sample_annotation))
sample = nusc.sample[5]
sd_token = sample["data"]["LIDAR_TOP"]
pc, times = LidarPointCloud.from_file_multisweep(nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=10)
print("multisweep points", pc.points.shape, "time lags", float(times.min()), float(times.max()))
path, boxes, _ = nusc.get_sample_data(sd_token)
print("get_sample_data boxes", len(boxes))
lidarseg = nusc.get("lidarseg", sd_token)
labels = np.fromfile(f"{root}/{lidarseg['filename']}", dtype=np.uint8)
pts = LidarPointCloud.from_file(f"{root}/{nusc.get('sample_data', sd_token)['filename']}")
assert labels.shape[0] == pts.points.shape[1], (labels.shape, pts.points.shape)
print("lidarseg labels", labels.shape[0], "classes", sorted(set(labels.tolist()))[:10])
pan = np.load(f"{root}/{nusc.get('panoptic', sd_token)['filename']}")["data"]
assert pan.shape[0] == pts.points.shape[1]
print("panoptic", pan.shape[0], "instances", len(set((pan % 1000).tolist())) - 1)
ann = nusc.get("sample_annotation", sample["anns"][0])
print("box_velocity", nusc.box_velocity(ann["token"]))
nusc.list_lidarseg_categories(sort_by="count")
log = nusc.get("log", nusc.scene[0]["log_token"])
m = nusc.get("map", log["map_token"])
mask = m["mask"].mask()
print("map mask", mask.shape, "drivable fraction", float((mask > 0).mean()))
if version == "v1.0-mini":
    splits = create_splits_scenes()
    names = {s["name"] for s in nusc.scene}
    assert set(splits["mini_train"]) <= names and set(splits["mini_val"]) <= names
    print("official mini splits match")
print("DEVKIT OK")
