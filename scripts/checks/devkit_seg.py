"""Run the official nuscenes-devkit segmentation evaluations on a submission folder and compare them
with `ghostpoint eval lidarseg` / `eval panoptic` outputs of the same folder (each task whose
prediction folder is there).

  python devkit_seg.py DATAROOT VERSION SPLIT PREDICTIONS OURS_DIR

DATAROOT/VERSION is any nuScenes tree with lidarseg and panoptic tables (a ghostpoint-written one
included: a split named in VERSION/splits.json is read from there, as ghostpoint does).
OURS_DIR holds lidarseg_metrics.json and panoptic_metrics.json. Prints the largest difference of each
file and exits 1 when one exceeds 1e-9. Needs the devkit and numpy importable; its plotting
dependencies are replaced by empty stand-in modules.
"""
import json
import math
import os
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__))))
import devkit_stubs  # noqa: E402

devkit_stubs.install()

import nuscenes.eval.lidarseg.utils as lidarseg_utils  # noqa: E402
from nuscenes.eval.lidarseg.evaluate import LidarSegEval  # noqa: E402
from nuscenes.eval.panoptic.evaluate import NuScenesPanopticEval  # noqa: E402
from nuscenes.nuscenes import NuScenes  # noqa: E402
from nuscenes.utils.splits import create_splits_scenes  # noqa: E402


def worst(ours, theirs, path=""):
    """Largest |difference| over the devkit's numbers; NaN must meet null."""
    if isinstance(theirs, dict):
        return max([worst(ours[k], v, f"{path}.{k}") for k, v in theirs.items()] + [(0.0, path)], key=lambda t: t[0])
    t = float(theirs)
    if math.isnan(t):
        return (0.0, path) if ours is None else (math.inf, path)
    return (abs(float(ours) - t), path)


def main(root, version, split, preds, ours_dir):
    splits_path = os.path.join(root, version, "splits.json")
    official = create_splits_scenes(verbose=False)
    if os.path.exists(splits_path):
        # As ghostpoint: a split named in splits.json is read from there, official names otherwise.
        with open(splits_path) as f:
            ours_splits = json.load(f)
        lidarseg_utils.create_splits_scenes = lambda verbose=False: {**official, **ours_splits}
    nusc = NuScenes(version=version, dataroot=root, verbose=False)
    checked, bad = [], False
    if os.path.isdir(os.path.join(preds, "lidarseg", split)):
        lidarseg = LidarSegEval(nusc, preds, split).evaluate()
        checked.append(("lidarseg", "lidarseg_metrics.json", lidarseg, f"mIoU {lidarseg['miou']:.6f}"))
    if os.path.isdir(os.path.join(preds, "panoptic", split)):
        out = tempfile.mkdtemp()
        NuScenesPanopticEval(nusc, preds, split, "segmentation", 15, out_dir=out).evaluate()
        with open(os.path.join(out, "segmentation-result.json")) as f:
            panoptic = json.load(f)
        checked.append(("panoptic", "panoptic_metrics.json", panoptic, f"PQ {panoptic['segmentation']['all']['PQ']:.6f}"))
    for name, file, theirs, headline in checked:
        with open(os.path.join(ours_dir, file)) as f:
            ours = json.load(f)
        d, where = worst(ours, theirs)
        print(f"{name}: devkit {headline}; largest difference {d:.3g} at {where}")
        bad |= not d <= 1e-9
    if not checked:
        print(f"no lidarseg/{split} or panoptic/{split} under {preds}")
        bad = True
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main(*sys.argv[1:6])
