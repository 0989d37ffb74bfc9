"""Make the segmentation devkit cross-check fixture used by `eval::seg::devkit_tests`.

Generates a seeded random scenario of 12 keyframes in 2 scenes: fine (32-class) lidarseg and panoptic
ground truth with stuff surfaces, noise, ignore-mapped categories, thing instances of every size about
the devkit's 15-point rule, and predictions with errors of every kind (wrong classes point by point and
segment by segment, merged and split instances, missed and invented instances, stuff predicted with
instance ids, samples whose ground truth is all ignore or holds no thing). It writes them in the
official layouts (`lidarseg/<split>/<token>_lidarseg.bin`, `panoptic/<split>/<token>_panoptic.npz`),
runs the devkit's own `LidarSegEval.evaluate` and `NuScenesPanopticEval.evaluate` (task segmentation,
min_inst_points 15) on a stand-in NuScenes object that serves those files, and stores:

  scenario.json           per sample: token, fine lidarseg GT, fine panoptic GT, lidarseg and panoptic predictions
  expected_lidarseg.json  what LidarSegEval.evaluate returned (Python json, NaN tokens)
  expected_panoptic.json  the devkit's segmentation-result.json

Run with nuscenes-devkit 1.2.0 and numpy importable (the devkit's plotting / dataset dependencies are
not needed and are replaced by empty stand-in modules), e.g. with the extracted wheel on PYTHONPATH:

  python make_devkit_fixture.py OUT_DIR
"""
import json
import os
import random
import shutil
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), *[".."] * 6, "scripts", "checks"))
import devkit_stubs  # noqa: E402

devkit_stubs.install(("pyquaternion",))

import nuscenes.eval.lidarseg.utils as lidarseg_utils  # noqa: E402
from nuscenes.eval.lidarseg.evaluate import LidarSegEval  # noqa: E402
from nuscenes.eval.panoptic.evaluate import NuScenesPanopticEval  # noqa: E402

# The official category indices (category.json of v1.0).
FINE = ["noise", "animal", "human.pedestrian.adult", "human.pedestrian.child", "human.pedestrian.construction_worker",
        "human.pedestrian.personal_mobility", "human.pedestrian.police_officer", "human.pedestrian.stroller",
        "human.pedestrian.wheelchair", "movable_object.barrier", "movable_object.debris", "movable_object.pushable_pullable",
        "movable_object.trafficcone", "static_object.bicycle_rack", "vehicle.bicycle", "vehicle.bus.bendy", "vehicle.bus.rigid",
        "vehicle.car", "vehicle.construction", "vehicle.emergency.ambulance", "vehicle.emergency.police", "vehicle.motorcycle",
        "vehicle.trailer", "vehicle.truck", "flat.driveable_surface", "flat.other", "flat.sidewalk", "flat.terrain",
        "static.manmade", "static.other", "static.vegetation", "vehicle.ego"]
THING_FINE = [2, 3, 4, 6, 9, 12, 14, 15, 16, 17, 18, 21, 22, 23]
IGNORED_THING_FINE = [1, 5, 7, 8, 10, 11, 13, 19, 20]
STUFF_FINE = [24, 25, 26, 27, 28, 30]
SPLIT = "val"


class FakeNusc:
    """What LidarSegEval, NuScenesPanopticEval and get_samples_in_eval_set read of a NuScenes object."""

    def __init__(self, dataroot, scenes):
        self.dataroot = dataroot
        self.version = "v1.0-fixture"
        self.lidarseg_name2idx_mapping = {n: i for i, n in enumerate(FINE)}
        self.scene, self.samples = [], {}
        for name, tokens in scenes:
            self.scene.append({"name": name, "token": name, "nbr_samples": len(tokens),
                               "first_sample_token": tokens[0], "last_sample_token": tokens[-1]})
            for i, t in enumerate(tokens):
                self.samples[t] = {"token": t, "data": {"LIDAR_TOP": t}, "next": tokens[i + 1] if i + 1 < len(tokens) else ""}
        self.lidarseg = [{"token": t, "sample_data_token": t, "filename": f"lidarseg/v1.0-fixture/{t}_lidarseg.bin"} for t in self.samples]
        self.panoptic = [{"token": t, "sample_data_token": t, "filename": f"panoptic/v1.0-fixture/{t}_panoptic.npz"} for t in self.samples]

    def get(self, table, token):
        if table == "sample":
            return self.samples[token]
        if table == "scene":
            return next(s for s in self.scene if s["token"] == token)
        if table in ("lidarseg", "panoptic"):
            return next(r for r in getattr(self, table) if r["sample_data_token"] == token)
        raise KeyError(table)


def coarse_of(mapper):
    return np.array([mapper.fine_idx_2_coarse_idx_mapping[i] for i in range(32)], dtype=np.int64)


def gt_sample(rnd, kind):
    """Fine panoptic ground truth (class * 1000 + instance) and the lidarseg labels (mostly its class)."""
    segs = []  # (fine class, instance, n points)
    if kind == "all_ignore":
        segs += [(0, 0, rnd.randint(20, 60)), (29, 0, rnd.randint(20, 60)), (31, 0, 10), (1, 1, 25)]
    else:
        for f in STUFF_FINE:
            if rnd.random() < 0.85:
                segs.append((f, 0, rnd.randint(5, 300)))
        segs += [(0, 0, rnd.randint(0, 40)), (29, 0, rnd.randint(0, 30)), (31, 0, rnd.choice([0, 0, 12]))]
        if kind != "no_things":
            inst = 1
            for _ in range(rnd.randint(5, 16)):
                f = rnd.choice(THING_FINE + THING_FINE + IGNORED_THING_FINE)
                n = rnd.choice([rnd.randint(1, 14), rnd.randint(13, 17), rnd.randint(15, 120)])
                segs.append((f, inst, n))
                inst += 1
    pan = np.concatenate([np.full(n, f * 1000 + i, dtype=np.int64) for f, i, n in segs if n > 0])
    perm = np.array(rnd.sample(range(len(pan)), len(pan)))
    pan = pan[perm]
    sem = pan // 1000
    # Void in box overlaps: a few thing points whose panoptic label is noise while lidarseg keeps the class.
    for j in range(len(pan)):
        if pan[j] % 1000 and rnd.random() < 0.03:
            pan[j] = 0
    return sem.astype(np.uint8), pan.astype(np.uint16)


def predict(rnd, sem_fine, pan_fine, coarse):
    gt = coarse[sem_fine]
    n = len(gt)
    # lidarseg: the right class mostly; whole segments of another class; point noise; anything on ignore.
    sem = gt.copy()
    for c in np.unique(gt):
        if c and rnd.random() < 0.15:
            sem[gt == c] = rnd.randint(1, 16)
    for j in range(n):
        if sem[j] == 0 or rnd.random() < 0.06:
            sem[j] = rnd.randint(1, 16)
    # panoptic: stuff as class * 1000 (sometimes with an instance id); things copied, merged, split,
    # relabelled or missed; a few invented instances carved out of stuff.
    pan = np.zeros(n, dtype=np.int64)
    cls = coarse[pan_fine // 1000]
    for j in range(n):
        c = cls[j] if cls[j] else sem[j]
        pan[j] = c * 1000
    next_id = 1
    ids = [v for v in np.unique(pan_fine) if v % 1000]
    for v in ids:
        m = pan_fine == v
        c = coarse[v // 1000]
        if c == 0:
            pan[m] = rnd.randint(1, 16) * 1000 + rnd.choice([0, 900])
            continue
        r = rnd.random()
        if r < 0.35:
            pan[m] = c * 1000 + next_id
        elif r < 0.5:
            pan[m] = c * 1000 + 1  # merged with every other instance so treated
        elif r < 0.65:
            idx = np.nonzero(m)[0]
            cut = int(len(idx) * rnd.choice([0.3, 0.5, 0.7]))
            pan[idx[:cut]] = c * 1000 + next_id
            pan[idx[cut:]] = c * 1000 + next_id + 1
            next_id += 1
        elif r < 0.8:
            pan[m] = (c % 10 + 1) * 1000 + next_id
        elif r < 0.9:
            pan[m] = rnd.randint(11, 16) * 1000
        else:
            idx = np.nonzero(m)[0]
            keep = idx[: max(1, int(len(idx) * 0.8))]
            pan[keep] = c * 1000 + next_id
        next_id += 1
    stuff = np.nonzero(cls >= 11)[0]
    for _ in range(rnd.randint(0, 3)):
        if len(stuff) < 20:
            break
        k = rnd.choice([8, 14, 15, 16, 40])
        pick = rnd.sample(list(stuff), min(k, len(stuff)))
        pan[pick] = rnd.randint(1, 10) * 1000 + 500 + next_id
        next_id += 1
    return sem.astype(np.uint8), pan.astype(np.uint16)


def main(out):
    rnd = random.Random(2026)
    kinds = ["normal"] * 12
    kinds[3], kinds[8] = "all_ignore", "no_things"
    tokens = [f"sd{s:03d}" for s in range(12)]
    scenes = [("scene-a", tokens[:7]), ("scene-b", tokens[7:])]
    lidarseg_utils.create_splits_scenes = lambda verbose=False: {SPLIT: [name for name, _ in scenes]}
    work = tempfile.mkdtemp()
    try:
        nusc = FakeNusc(work, scenes)
        for d in ("lidarseg/v1.0-fixture", "panoptic/v1.0-fixture", f"results/lidarseg/{SPLIT}", f"results/panoptic/{SPLIT}"):
            os.makedirs(os.path.join(work, d))
        coarse = coarse_of(lidarseg_utils.LidarsegClassMapper(nusc))
        samples = []
        for t, kind in zip(tokens, kinds):
            sem_fine, pan_fine = gt_sample(rnd, kind)
            sem, pan = predict(rnd, sem_fine, pan_fine, coarse)
            sem_fine.tofile(os.path.join(work, f"lidarseg/v1.0-fixture/{t}_lidarseg.bin"))
            np.savez_compressed(os.path.join(work, f"panoptic/v1.0-fixture/{t}_panoptic.npz"), data=pan_fine)
            sem.tofile(os.path.join(work, f"results/lidarseg/{SPLIT}/{t}_lidarseg.bin"))
            np.savez_compressed(os.path.join(work, f"results/panoptic/{SPLIT}/{t}_panoptic.npz"), data=pan)
            samples.append({"token": t, "gt_lidarseg": sem_fine.tolist(), "gt_panoptic": pan_fine.tolist(),
                            "pred_lidarseg": sem.tolist(), "pred_panoptic": pan.tolist()})
        results = os.path.join(work, "results")
        lidarseg = LidarSegEval(nusc, results, SPLIT).evaluate()
        lidarseg["iou_per_class"] = {k: float(v) for k, v in lidarseg["iou_per_class"].items()}
        NuScenesPanopticEval(nusc, results, SPLIT, "segmentation", 15, out_dir=os.path.join(work, "pan")).evaluate()
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "scenario.json"), "w") as f:
            json.dump({"split": SPLIT, "scenes": [[n, ts] for n, ts in scenes], "samples": samples}, f, separators=(",", ":"))
        with open(os.path.join(out, "expected_lidarseg.json"), "w") as f:
            json.dump(lidarseg, f, indent=2)
        shutil.copy(os.path.join(work, "pan", "segmentation-result.json"), os.path.join(out, "expected_panoptic.json"))
    finally:
        shutil.rmtree(work)


if __name__ == "__main__":
    main(sys.argv[1])
