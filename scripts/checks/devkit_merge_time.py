"""Time the official devkit's LidarPointCloud.from_file_multisweep (keyframe + 9 sweeps into the
keyframe's LiDAR frame) on the last keyframe of a tree, for comparison with `ghostpoint bench loader`.
Usage: python devkit_merge_time.py DATAROOT VERSION"""
import sys, time
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
nusc = NuScenes(version=sys.argv[2], dataroot=sys.argv[1], verbose=False)
sample = nusc.sample[-1]
times = []
for _ in range(20):
    t = time.perf_counter()
    pc, _ = LidarPointCloud.from_file_multisweep(nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=10)
    times.append((time.perf_counter() - t) * 1e3)
times.sort()
print(f"devkit from_file_multisweep: {pc.points.shape[1]} points, median {times[len(times)//2]:.2f} ms")
