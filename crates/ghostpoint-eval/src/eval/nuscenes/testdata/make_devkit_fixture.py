"""Make the nuScenes devkit cross-check fixture used by `eval::nuscenes::devkit_tests`.

Generates a seeded random scene set (ground truth, ego positions, bicycle racks and a results file with
noisy, missed and false detections, tied scores and NaN velocities), runs the official devkit's
filtering and `DetectionEval.evaluate` on it, and stores inputs and outputs:

  scenario.json         ground truth + per-sample ego translation and bike racks (Python json, NaN tokens)
  results.json          the submission (as the devkit reads it)
  expected_summary.json the devkit's metrics_summary content (its `DetectionMetrics.serialize()` + meta)
  expected_details.json a few entries of the devkit's metrics_details content

Run with nuscenes-devkit 1.2.0, numpy and pyquaternion installed (the devkit's plotting / dataset
dependencies are not needed and are replaced by empty stand-in modules):

  python make_devkit_fixture.py OUT_DIR
"""
import json
import math
import os
import random
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), *[".."] * 6, "scripts", "checks"))
import devkit_stubs  # noqa: E402

devkit_stubs.install()

from nuscenes.eval.common.config import config_factory  # noqa: E402
from nuscenes.eval.common.data_classes import EvalBoxes  # noqa: E402
from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_prediction  # noqa: E402
from nuscenes.eval.detection.data_classes import DetectionBox  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402

CLASSES = ["car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle", "traffic_cone", "barrier"]
ATTRS = {
    "car": ["vehicle.moving", "vehicle.parked", "vehicle.stopped"],
    "truck": ["vehicle.moving", "vehicle.parked", "vehicle.stopped"],
    "bus": ["vehicle.moving", "vehicle.parked", "vehicle.stopped"],
    "trailer": ["vehicle.moving", "vehicle.parked", "vehicle.stopped"],
    "construction_vehicle": ["vehicle.moving", "vehicle.parked", "vehicle.stopped"],
    "pedestrian": ["pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"],
    "motorcycle": ["cycle.with_rider", "cycle.without_rider"],
    "bicycle": ["cycle.with_rider", "cycle.without_rider"],
    "traffic_cone": [""],
    "barrier": [""],
}
SIZES = {"car": (1.9, 4.6, 1.7), "truck": (2.5, 7.0, 3.0), "bus": (2.9, 11.0, 3.5), "trailer": (2.9, 12.0, 3.9),
         "construction_vehicle": (2.8, 6.5, 3.2), "pedestrian": (0.7, 0.7, 1.8), "motorcycle": (0.8, 2.1, 1.5),
         "bicycle": (0.6, 1.7, 1.3), "traffic_cone": (0.4, 0.4, 1.1), "barrier": (2.5, 0.5, 1.0)}


def r3(x):
    return round(x, 3)


def quat_yaw(yaw):
    return [r3(math.cos(yaw / 2)), 0.0, 0.0, r3(math.sin(yaw / 2))]


class FakeNusc:
    """The four tables add_center_dist and filter_eval_boxes read."""

    def __init__(self, samples):
        self.samples = samples

    def get(self, table, token):
        if table == "sample":
            s = self.samples[token]
            return {"data": {"LIDAR_TOP": token}, "anns": [f"{token}/rack{i}" for i in range(len(s["bike_racks"]))]}
        if table == "sample_data":
            return {"ego_pose_token": token}
        if table == "ego_pose":
            return {"translation": self.samples[token]["ego_translation"]}
        if table == "sample_annotation":
            sample, i = token.split("/rack")
            r = self.samples[sample]["bike_racks"][int(i)]
            return {"category_name": "static_object.bicycle_rack", **r}
        raise KeyError(table)


def main(out):
    rnd = random.Random(2024)
    samples, gt, results = {}, {}, {}
    for s in range(30):
        token = f"sample{s:03d}"
        ego = [r3(rnd.uniform(-500, 500)), r3(rnd.uniform(-500, 500)), 0.0]
        racks = []
        gts, preds = [], []
        for k in range(rnd.randint(8, 20) if s else 20):
            c = rnd.choice(CLASSES)
            w, l, h = SIZES[c]
            d, a = rnd.uniform(0, 58), rnd.uniform(-math.pi, math.pi)
            xyz = [r3(ego[0] + d * math.cos(a)), r3(ego[1] + d * math.sin(a)), r3(rnd.uniform(0, 2))]
            yaw = rnd.uniform(-math.pi, math.pi)
            vel = [r3(rnd.gauss(0, 3)), r3(rnd.gauss(0, 3))] if rnd.random() > 0.1 else [float("nan"), float("nan")]
            g = {"sample_token": token, "translation": xyz, "size": [r3(w * rnd.uniform(0.8, 1.2)), r3(l * rnd.uniform(0.8, 1.2)), r3(h)],
                 "rotation": quat_yaw(yaw), "velocity": vel, "num_pts": rnd.choice([0, 1, 5, 30]) if rnd.random() < 0.15 else 12,
                 "detection_name": c, "attribute_name": rnd.choice(ATTRS[c]) if rnd.random() > 0.05 else ""}
            gts.append(g)
            if c in ("bicycle", "motorcycle") and rnd.random() < 0.3:
                racks.append({"translation": [xyz[0] + 0.2, xyz[1], xyz[2]], "size": [2.0, 3.0, 1.5], "rotation": quat_yaw(rnd.uniform(-3, 3))})
            if rnd.random() < 0.8:
                noise = rnd.choice([0.1, 0.4, 1.2, 3.0])
                flip = math.pi if (c == "barrier" and rnd.random() < 0.3) else 0.0
                p = {"sample_token": token,
                     "translation": [r3(xyz[0] + rnd.gauss(0, noise)), r3(xyz[1] + rnd.gauss(0, noise)), r3(xyz[2] + rnd.gauss(0, 0.2))],
                     "size": [r3(x * rnd.uniform(0.85, 1.15)) for x in g["size"]],
                     "rotation": quat_yaw(yaw + flip + rnd.gauss(0, 0.3)),
                     "velocity": [r3(rnd.gauss(0, 3)), r3(rnd.gauss(0, 3))] if rnd.random() > 0.05 else [float("nan"), 0.0],
                     "detection_name": c if rnd.random() > 0.05 else rnd.choice(CLASSES),
                     # Two decimals: many exact ties across samples.
                     "detection_score": round(rnd.uniform(0.05, 1.0), 2),
                     "attribute_name": rnd.choice(ATTRS[c])}
                p["attribute_name"] = rnd.choice(ATTRS[p["detection_name"]])
                preds.append(p)
        for _ in range(rnd.randint(0, 6)):
            c = rnd.choice(CLASSES)
            d, a = rnd.uniform(0, 60), rnd.uniform(-math.pi, math.pi)
            preds.append({"sample_token": token, "translation": [r3(ego[0] + d * math.cos(a)), r3(ego[1] + d * math.sin(a)), 1.0],
                          "size": list(SIZES[c]), "rotation": quat_yaw(rnd.uniform(-3, 3)), "velocity": [0.0, 0.0],
                          "detection_name": c, "detection_score": round(rnd.uniform(0.05, 0.6), 2), "attribute_name": rnd.choice(ATTRS[c])})
        samples[token] = {"ego_translation": ego, "bike_racks": racks}
        gt[token] = gts
        results[token] = preds
    # Results in a shuffled sample order (the first one non-empty: the devkit's filter reads its first box).
    order = list(results)
    rnd.shuffle(order)
    order.sort(key=lambda t: len(results[t]) == 0)
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "scenario.json"), "w") as f:
        json.dump({"samples": samples, "gt": gt}, f, separators=(",", ":"))
    with open(os.path.join(out, "results.json"), "w") as f:
        json.dump({"meta": {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False},
                   "results": {t: results[t] for t in order}}, f, separators=(",", ":"))

    cfg = config_factory("detection_cvpr_2019")
    nusc = FakeNusc(samples)
    gt_boxes = EvalBoxes()
    for t in samples:
        gt_boxes.add_boxes(t, [DetectionBox(sample_token=b["sample_token"], translation=b["translation"], size=b["size"],
                                            rotation=b["rotation"], velocity=b["velocity"], num_pts=b["num_pts"],
                                            detection_name=b["detection_name"], detection_score=-1.0,
                                            attribute_name=b["attribute_name"]) for b in gt[t]])
    pred_boxes, meta = load_prediction(os.path.join(out, "results.json"), cfg.max_boxes_per_sample, DetectionBox)
    assert set(pred_boxes.sample_tokens) == set(gt_boxes.sample_tokens)
    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.verbose = cfg, False
    ev.gt_boxes = filter_eval_boxes(nusc, add_center_dist(nusc, gt_boxes), cfg.class_range)
    ev.pred_boxes = filter_eval_boxes(nusc, add_center_dist(nusc, pred_boxes), cfg.class_range)
    metrics, md_list = ev.evaluate()
    summary = metrics.serialize()
    summary["meta"] = meta
    summary["eval_time"] = 0.0
    with open(os.path.join(out, "expected_summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    details = md_list.serialize()
    keep = ["car:2.0", "pedestrian:0.5", "barrier:2.0", "bicycle:1.0", "traffic_cone:4.0", "truck:0.5"]
    with open(os.path.join(out, "expected_details.json"), "w") as f:
        json.dump({k: details[k] for k in keep}, f, separators=(",", ":"))
    print("mAP %.4f NDS %.4f" % (metrics.mean_ap, metrics.nd_score))


if __name__ == "__main__":
    main(sys.argv[1])
