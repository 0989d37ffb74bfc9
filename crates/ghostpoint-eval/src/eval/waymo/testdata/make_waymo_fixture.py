"""Make the Waymo cross-check fixture used by `eval::waymo::waymo_tests`.

Generates seeded random frames (ground truth of all four types with random point counts and
difficulty labels, noisy / duplicated / missing / false predictions with float32 values), applies the
ground-truth preparation of Waymo's `compute_detection_metrics_main` (drop boxes without points; an
unset difficulty becomes LEVEL_2 at <= 5 points, else LEVEL_1), and runs Waymo's own detection-metrics
op (`py_metrics_ops.detection_metrics`, the C++ `ComputeDetectionMetrics`) with the configuration of
that tool's `GetConfig`. Writes:

  scenario.json   {"gt": [...], "pred": [...]}: objects with context, timestamp, type, box
                  [x, y, z, length, width, height, heading], score, points, difficulty; every
                  number is a float32 value (read it as f32, as Waymo's op does)
  expected.json   {breakdown name: [mAP, mAPH]} in Waymo's order

Needs waymo-open-dataset-tf-2-12-0 1.6.7 with tensorflow(-cpu) 2.13 and numpy 1.23:

  python make_waymo_fixture.py OUT_DIR
"""
import json
import math
import os
import random
import sys

import numpy as np
import tensorflow as tf
from waymo_open_dataset import label_pb2
from waymo_open_dataset.metrics.ops import py_metrics_ops
from waymo_open_dataset.metrics.python import config_util_py
from waymo_open_dataset.protos import breakdown_pb2, metrics_pb2


def get_config():
    c = metrics_pb2.Config()
    for gen in (breakdown_pb2.Breakdown.OBJECT_TYPE, breakdown_pb2.Breakdown.RANGE):
        c.breakdown_generator_ids.append(gen)
        d = c.difficulties.add()
        d.levels.append(label_pb2.Label.LEVEL_1)
        d.levels.append(label_pb2.Label.LEVEL_2)
    c.matcher_type = metrics_pb2.MatcherProto.TYPE_HUNGARIAN
    c.iou_thresholds.extend([0.0, 0.7, 0.5, 0.5, 0.5])
    c.box_type = label_pb2.Label.Box.TYPE_3D
    for i in range(100):
        c.score_cutoffs.append(i * 0.01)
    c.score_cutoffs.append(1.0)
    return c


def f32(x):
    """A float32 value, as the shortest decimal that reads back as that float32."""
    return float(str(np.float32(x)))


SIZES = {1: (4.5, 2.0, 1.7), 2: (0.8, 0.8, 1.8), 3: (0.6, 0.2, 0.8), 4: (1.8, 0.7, 1.7)}


def main(out):
    rnd = random.Random(7)
    gt, pred = [], []
    for f in range(30):
        ctx, ts = f"segment-{f // 10}", 1_000_000 + 100_000 * (f % 10)
        for _ in range(rnd.randint(5, 25)):
            t = rnd.choice([1, 1, 2, 2, 3, 4])
            l, w, h = (s * rnd.uniform(0.85, 1.15) for s in SIZES[t])
            d, a = rnd.uniform(2, 80), rnd.uniform(-math.pi, math.pi)
            box = [f32(d * math.cos(a)), f32(d * math.sin(a)), f32(rnd.uniform(-1, 3)), f32(l), f32(w), f32(h), f32(rnd.uniform(-math.pi, math.pi))]
            pts = rnd.choice([0, 1, 3, 5, 6, 20, 100])
            g = {"context": ctx, "timestamp": ts, "type": t, "box": box, "score": 1.0, "points": pts, "difficulty": rnd.choice([0, 0, 0, 1, 2])}
            gt.append(g)
            for _ in range(rnd.choice([0, 1, 1, 1, 2])):
                s = rnd.choice([0.05, 0.15, 0.3])
                p = list(box)
                p[0] = f32(p[0] + rnd.gauss(0, s))
                p[1] = f32(p[1] + rnd.gauss(0, s))
                p[2] = f32(p[2] + rnd.gauss(0, 0.1))
                p[3] = f32(p[3] * rnd.uniform(0.9, 1.1))
                p[6] = f32(p[6] + (math.pi if rnd.random() < 0.1 else 0.0) + rnd.gauss(0, 0.2))
                pt = t if rnd.random() > 0.05 else rnd.choice([1, 2, 3, 4])
                pred.append({"context": ctx, "timestamp": ts, "type": pt, "box": p, "score": f32(rnd.random()), "points": 0, "difficulty": 0})
        for _ in range(rnd.randint(0, 4)):
            t = rnd.choice([1, 2, 3, 4])
            d, a = rnd.uniform(2, 80), rnd.uniform(-math.pi, math.pi)
            box = [f32(d * math.cos(a)), f32(d * math.sin(a)), 0.5] + [f32(s) for s in SIZES[t]] + [0.0]
            pred.append({"context": ctx, "timestamp": ts, "type": t, "box": box, "score": f32(rnd.random() * 0.5), "points": 0, "difficulty": 0})
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "scenario.json"), "w") as fh:
        json.dump({"gt": gt, "pred": pred}, fh, separators=(",", ":"))

    # compute_detection_metrics_main's GT preparation; frames numbered in its key order.
    gt_ok = [dict(g, difficulty=(2 if g["points"] <= 5 else 1) if g["difficulty"] == 0 else g["difficulty"]) for g in gt if g["points"] > 0]
    keys = sorted({(o["context"] + "_0", o["timestamp"]) for o in gt_ok + pred})
    fid = {k: i for i, k in enumerate(keys)}
    key = lambda o: fid[(o["context"] + "_0", o["timestamp"])]
    cfg = get_config()
    res = py_metrics_ops.detection_metrics(
        prediction_bbox=tf.constant([o["box"] for o in pred], tf.float32),
        prediction_type=tf.constant([o["type"] for o in pred], tf.uint8),
        prediction_score=tf.constant([o["score"] for o in pred], tf.float32),
        prediction_frame_id=tf.constant([key(o) for o in pred], tf.int64),
        prediction_overlap_nlz=tf.zeros([len(pred)], tf.bool),
        ground_truth_bbox=tf.constant([o["box"] for o in gt_ok], tf.float32),
        ground_truth_type=tf.constant([o["type"] for o in gt_ok], tf.uint8),
        ground_truth_frame_id=tf.constant([key(o) for o in gt_ok], tf.int64),
        ground_truth_difficulty=tf.constant([o["difficulty"] for o in gt_ok], tf.uint8),
        config=cfg.SerializeToString())
    names = config_util_py.get_breakdown_names_from_config(cfg)
    ap = res.average_precision.numpy()
    aph = res.average_precision_ha_weighted.numpy()
    expected = {n: [float(a), float(h)] for n, a, h in zip(names, ap, aph)}
    with open(os.path.join(out, "expected.json"), "w") as fh:
        json.dump(expected, fh, indent=1)
    for n in names[:8]:
        print("%s: [mAP %g] [mAPH %g]" % (n, expected[n][0], expected[n][1]))


if __name__ == "__main__":
    main(sys.argv[1])
