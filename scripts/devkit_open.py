"""Open a nuScenes table set with the official devkit (nuscenes-devkit's NuScenes(...)) and print one
JSON line: seconds, row counts and the process's peak resident memory. Used by scripts/bench-tables
beside `ghostpoint bench tables` on the same tables."""
import json, resource, sys, time

from nuscenes.nuscenes import NuScenes

dataroot, version = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
secs = time.perf_counter() - t0
peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
print(json.dumps({"tool": "nuscenes-devkit", "dataroot": dataroot, "version": version, "open_s": secs, "peak_rss_mib": peak_mib,
                  "scenes": len(nusc.scene), "samples": len(nusc.sample), "sample_data": len(nusc.sample_data),
                  "annotations": len(nusc.sample_annotation), "instances": len(nusc.instance), "ego_poses": len(nusc.ego_pose)}))
