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
import importlib.abc
import importlib.machinery
import json
import math
import os
import sys
import tempfile
import types

STUBBED = ("cv2", "matplotlib", "sklearn", "shapely", "descartes", "PIL", "cachetools", "fire", "pycocotools", "scipy", "pandas")


class _Stub(types.ModuleType):
    def __getattr__(self, k):
        if k.startswith("__"):
            raise AttributeError(k)
        return _Stub(self.__name__ + "." + k)

    def __call__(self, *a, **kw):
        return _Stub("call")


class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in STUBBED:
            return importlib.machinery.ModuleSpec(name, self, is_package=True)
        return None

    def create_module(self, spec):
        m = _Stub(spec.name)
        m.__path__ = []
        return m

    def exec_module(self, module):
        pass


sys.meta_path.insert(0, _Finder())
_tqdm = types.ModuleType("tqdm")
_tqdm.tqdm = lambda it, **kw: it
sys.modules["tqdm"] = _tqdm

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
