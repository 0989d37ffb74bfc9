//! Hand-worked cases for the Waymo metric, a randomized check of the per-frame shortcut against a
//! plain per-cutoff Hungarian, and an ignored timing test.
use super::measure::{measure_frame, subsets, waymo_iou_3d, GtRef};
use super::*;
use crate::geom::matching::max_weight_assignment;
use crate::util::rng::Rng;

fn obj(t: WaymoType, center: [f64; 3], yaw: f64, score: f32, pts: i32, level: i32) -> WaymoEvalBox {
    WaymoEvalBox {
        context_name: "ctx".into(),
        timestamp_micros: 1,
        object_type: t,
        bbox: Box3d::new(center, [4.0, 2.0, 2.0], yaw),
        score,
        num_lidar_points_in_box: pts,
        detection_difficulty_level: level,
    }
}

fn veh(center: [f64; 3], score: f32) -> WaymoEvalBox {
    obj(WaymoType::Vehicle, center, 0.3, score, 10, 0)
}

fn ap(m: &WaymoMetrics, name: &str) -> (f32, f32) {
    let b = m.get(name).unwrap_or_else(|| panic!("no breakdown {name}"));
    (b.map, b.maph)
}

const V1: &str = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1";
const V2: &str = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2";

#[test]
fn one_perfect_prediction() {
    let g = veh([10.0, 0.0, 0.0], 1.0);
    let m = evaluate(std::slice::from_ref(&g), &[WaymoEvalBox { score: 0.9, ..g.clone() }], &WaymoConfig::default()).unwrap();
    assert_eq!(m.breakdowns.len(), 2 * (4 + 12));
    assert_eq!(m.num_frames, 1);
    for n in [V1, V2, "RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_1", "RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_2"] {
        let (a, h) = ap(&m, n);
        assert!((a - 1.0).abs() < 1e-6 && (h - 1.0).abs() < 1e-6, "{n}: {a} {h}");
    }
    assert_eq!(ap(&m, "RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_2"), (0.0, 0.0));
    assert_eq!(ap(&m, "OBJECT_TYPE_TYPE_SIGN_LEVEL_2"), (0.0, 0.0));
    let text = m.render();
    assert!(text.starts_with("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1: [mAP 1] [mAPH 1]\n"), "{text}");
    assert!(text.contains("RANGE_TYPE_CYCLIST_[50, +inf)_LEVEL_2: [mAP 0] [mAPH 0]\n"));
    assert_eq!(text.lines().count(), 32);
    // Counts at cutoff 0 and at cutoff 1.0 (the prediction's 0.9 is below it).
    let b = m.get(V2).unwrap();
    assert_eq!((b.tps[0], b.fps[0], b.fns[0]), (1, 0, 0));
    assert_eq!((b.tps[100], b.fps[100], b.fns[100]), (0, 0, 1));
    assert_eq!((b.tps[90], b.tps[91]), (1, 0)); // 0.9 ≥ 0.9f, not ≥ 0.91f
}

#[test]
fn heading_flip_keeps_ap_and_zeroes_aph() {
    let g = veh([10.0, 5.0, 0.0], 1.0);
    let mut p = g.clone();
    p.bbox.yaw += std::f64::consts::PI;
    p.score = 0.7;
    let m = evaluate(&[g], &[p], &WaymoConfig::default()).unwrap();
    let (a, h) = ap(&m, V2);
    assert!((a - 1.0).abs() < 1e-6 && h.abs() < 1e-6, "{a} {h}");
}

#[test]
fn iou_threshold_decides_tp_or_fp_plus_fn() {
    let g = veh([10.0, 0.0, 0.0], 1.0);
    let shifted = |d: f64| {
        let mut p = g.clone();
        p.bbox.yaw = 0.0;
        p.bbox.center[0] += d;
        p.score = 0.5;
        p
    };
    let mut g0 = g.clone();
    g0.bbox.yaw = 0.0;
    // Shift along the length: IoU = (4 − d) / (4 + d).
    let below = shifted(0.74); // 0.688 < 0.7
    let above = shifted(0.66); // 0.717 ≥ 0.7
    assert!(waymo_iou_3d(&below.bbox, &g0.bbox) < 0.7 && waymo_iou_3d(&above.bbox, &g0.bbox) >= 0.7);
    let m = evaluate(std::slice::from_ref(&g0), &[below], &WaymoConfig::default()).unwrap();
    let b = m.get(V2).unwrap();
    assert_eq!((b.tps[0], b.fps[0], b.fns[0]), (0, 1, 1));
    assert_eq!(b.map, 0.0);
    let m = evaluate(&[g0], &[above], &WaymoConfig::default()).unwrap();
    assert!((m.get(V2).unwrap().map - 1.0).abs() < 1e-6);
    // The same shift is a match for a pedestrian (threshold 0.5).
    let mut gp = obj(WaymoType::Pedestrian, [10.0, 0.0, 0.0], 0.0, 1.0, 10, 0);
    gp.bbox.size = [4.0, 2.0, 2.0];
    let mut pp = gp.clone();
    pp.bbox.center[0] += 0.74;
    let m = evaluate(&[gp], &[pp], &WaymoConfig::default()).unwrap();
    assert!((ap(&m, "OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2").0 - 1.0).abs() < 1e-6);
}

#[test]
fn difficulty_rules() {
    let a = obj(WaymoType::Vehicle, [0.0, 0.0, 0.0], 0.0, 1.0, 10, 0); // → LEVEL_1
    let b = obj(WaymoType::Vehicle, [10.0, 0.0, 0.0], 0.0, 1.0, 3, 0); // ≤ 5 points → LEVEL_2
    let c = obj(WaymoType::Vehicle, [20.0, 0.0, 0.0], 0.0, 1.0, 3, 1); // annotator LEVEL_1 stays
    let d = obj(WaymoType::Vehicle, [-20.0, 0.0, 0.0], 0.0, 1.0, 0, 0); // no points → dropped
    let pa = WaymoEvalBox { score: 0.9, ..a.clone() };
    let pd = WaymoEvalBox { score: 0.8, ..d.clone() }; // its GT is gone → FP
    let m = evaluate(&[a, b.clone(), c, d], &[pa, pd], &WaymoConfig::default()).unwrap();
    let l2 = m.get(V2).unwrap();
    assert_eq!((l2.tps[0], l2.fps[0], l2.fns[0]), (1, 1, 2));
    let l1 = m.get(V1).unwrap();
    assert_eq!((l1.tps[0], l1.fps[0], l1.fns[0]), (1, 1, 1));
    // Best precision 1 (cutoffs in (0.8, 0.9]) at recall 1/3 (L2) and 1/2 (L1): AP = that recall.
    assert!((l2.map - 1.0 / 3.0).abs() < 1e-5, "{}", l2.map);
    assert!((l1.map - 0.5).abs() < 1e-5, "{}", l1.map);
    // A prediction matched to a LEVEL_2 GT is a TP at LEVEL_1 too, and the unmatched LEVEL_2 GT
    // is no FN there.
    let pb = WaymoEvalBox { score: 0.9, ..b.clone() };
    let m = evaluate(std::slice::from_ref(&b), &[pb], &WaymoConfig::default()).unwrap();
    assert!((m.get(V1).unwrap().map - 1.0).abs() < 1e-6);
    let m = evaluate(&[b], &[], &WaymoConfig::default()).unwrap();
    let l1 = m.get(V1).unwrap();
    assert_eq!((l1.tps[0], l1.fps[0], l1.fns[0]), (0, 0, 0));
    assert_eq!(m.get(V2).unwrap().fns[0], 1);
    let bad = obj(WaymoType::Vehicle, [0.0; 3], 0.0, 1.0, 10, 7);
    let e = evaluate(&[bad], &[], &WaymoConfig::default()).unwrap_err().to_string();
    assert!(e.contains("detection_difficulty_level 7"), "{e}");
}

#[test]
fn range_breakdown_uses_3d_distance_and_shards_predictions() {
    // xy distance 29 but 3-D distance 30.08 → [30, 50).
    let g = veh([29.0, 0.0, 8.0], 1.0);
    let m = evaluate(std::slice::from_ref(&g), &[WaymoEvalBox { score: 0.6, ..g.clone() }], &WaymoConfig::default()).unwrap();
    assert!((ap(&m, "RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_2").0 - 1.0).abs() < 1e-6);
    assert_eq!(ap(&m, "RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_2").0, 0.0);
    // GT just inside 30 m, prediction just outside: a TP for OBJECT_TYPE, but FN + FP for RANGE.
    let g = veh([29.95, 0.0, 0.0], 1.0);
    let mut p = g.clone();
    p.bbox.center[0] = 30.05;
    p.score = 0.6;
    let m = evaluate(&[g], &[p], &WaymoConfig::default()).unwrap();
    assert!((ap(&m, V2).0 - 1.0).abs() < 1e-6);
    let near = m.get("RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_2").unwrap();
    let mid = m.get("RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_2").unwrap();
    assert_eq!((near.tps[0], near.fps[0], near.fns[0]), (0, 0, 1));
    assert_eq!((mid.tps[0], mid.fps[0], mid.fns[0]), (0, 1, 0));
}

#[test]
fn empty_inputs_and_bad_boxes() {
    let m = evaluate(&[], &[], &WaymoConfig::default()).unwrap();
    assert_eq!(m.num_frames, 0);
    assert!(m.breakdowns.iter().all(|b| b.map == 0.0 && b.maph == 0.0));
    let g = veh([10.0, 0.0, 0.0], 1.0);
    let m = evaluate(std::slice::from_ref(&g), &[], &WaymoConfig::default()).unwrap();
    assert_eq!(ap(&m, V2), (0.0, 0.0));
    let mut bad = g.clone();
    bad.bbox.center[1] = f64::NAN;
    let e = evaluate(&[g], &[bad], &WaymoConfig::default()).unwrap_err().to_string();
    assert!(e.contains("predictions") && e.contains("object 0"), "{e}");
    // JSON output is keyed by breakdown names and has the ALL_NS means.
    let path = std::env::temp_dir().join(format!("gp-waymo-{}.json", std::process::id()));
    m.write_json(&path).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    assert!(v["breakdowns"][V2]["mAPH"].is_number());
    assert_eq!(v["breakdowns"]["RANGE_TYPE_SIGN_[50, +inf)_LEVEL_1"]["recalls"].as_array().unwrap().len(), 101);
    assert!(v["ALL_NS_LEVEL_2"]["mAPH"].is_number());
    std::fs::remove_file(&path).unwrap();
}

/// Random frame of `n` GT and about `n` predictions of all types, clustered so that components
/// with several boxes occur.
fn random_frame(rng: &mut Rng, n: usize, ctx: &str, ts: i64) -> (Vec<WaymoEvalBox>, Vec<WaymoEvalBox>) {
    let types = [WaymoType::Vehicle, WaymoType::Pedestrian, WaymoType::Sign, WaymoType::Cyclist];
    let mut gt = Vec::new();
    let mut pr = Vec::new();
    for _ in 0..n {
        let t = types[rng.below(4) as usize];
        let size = match t {
            WaymoType::Vehicle => [rng.range(3.5, 5.0), rng.range(1.7, 2.1), rng.range(1.4, 1.8)],
            _ => [rng.range(0.5, 1.8), rng.range(0.5, 0.9), rng.range(1.5, 1.9)],
        };
        let c = [rng.range(-70.0, 70.0), rng.range(-70.0, 70.0), rng.range(-0.5, 0.5)];
        let yaw = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
        let g = WaymoEvalBox {
            context_name: ctx.into(),
            timestamp_micros: ts,
            object_type: t,
            bbox: Box3d::new(c, size, yaw),
            score: 1.0,
            num_lidar_points_in_box: rng.below(40) as i32,
            detection_difficulty_level: if rng.bernoulli(0.2) { 2 } else { 0 },
        };
        // 0-2 predictions near each GT, sometimes of the wrong type.
        for _ in 0..rng.below(3) {
            let mut p = g.clone();
            p.bbox.center[0] += rng.normal() * 0.3;
            p.bbox.center[1] += rng.normal() * 0.3;
            p.bbox.yaw += rng.normal() * 0.3;
            p.score = rng.uniform() as f32;
            if rng.bernoulli(0.1) {
                p.object_type = types[rng.below(4) as usize];
            }
            pr.push(p);
        }
        gt.push(g);
    }
    (gt, pr)
}

#[test]
fn component_shortcut_equals_plain_hungarian_per_cutoff() {
    let cfg = WaymoConfig::default();
    let mut rng = Rng::new(99);
    let mut contested = 0; // GT boxes that several predictions could match: non-trivial components
    for f in 0..30 {
        // Dense frames (a 10 m square) so that multi-box components appear.
        let (mut gt, mut pr) = random_frame(&mut rng, 12, "c", f);
        for b in gt.iter_mut().chain(pr.iter_mut()) {
            b.bbox.center[0] *= 0.07;
            b.bbox.center[1] *= 0.07;
        }
        let gts: Vec<GtRef> = gt
            .iter()
            .filter(|g| g.num_lidar_points_in_box > 0)
            .map(|g| GtRef {
                obj: g,
                level: if g.detection_difficulty_level == 2 || g.num_lidar_points_in_box <= 5 { 2 } else { 1 },
            })
            .collect();
        let preds: Vec<&WaymoEvalBox> = pr.iter().collect();
        for g in &gts {
            let n = preds
                .iter()
                .filter(|p| {
                    p.object_type == g.obj.object_type
                        && waymo_iou_3d(&p.bbox, &g.obj.bbox) >= cfg.iou_thresholds[p.object_type as usize]
                })
                .count();
            contested += (n >= 2) as usize;
        }
        let fast = measure_frame(&gts, &preds, &cfg);
        let nc = cfg.score_cutoffs.len();
        for (si, (gen, shard)) in subsets(&cfg).iter().enumerate() {
            let gs: Vec<usize> =
                (0..gts.len()).filter(|&i| gen.shard(gts[i].obj.object_type, gts[i].obj.bbox.center) == Some(*shard)).collect();
            for (ci, &cut) in cfg.score_cutoffs.iter().enumerate() {
                let ps: Vec<usize> = (0..preds.len())
                    .filter(|&i| preds[i].score >= cut && gen.shard(preds[i].object_type, preds[i].bbox.center) == Some(*shard))
                    .collect();
                let mut w = vec![0i64; ps.len() * gs.len()];
                for (a, &p) in ps.iter().enumerate() {
                    for (b, &g) in gs.iter().enumerate() {
                        let iou = if preds[p].object_type == gts[g].obj.object_type {
                            waymo_iou_3d(&preds[p].bbox, &gts[g].obj.bbox)
                        } else {
                            0.0
                        };
                        if iou >= cfg.iou_thresholds[preds[p].object_type as usize] {
                            w[a * gs.len() + b] = (iou * 1e6f32).round() as i64;
                        }
                    }
                }
                let m = max_weight_assignment(&w, ps.len(), gs.len());
                let tps = m.iter().filter(|x| x.is_some()).count() as i64;
                let weight: i64 = m.iter().enumerate().filter_map(|(r, c)| c.map(|c| w[r * gs.len() + c])).sum();
                for (li, level) in cfg.levels.iter().enumerate() {
                    let got = fast[(si * cfg.levels.len() + li) * nc + ci];
                    let matched: Vec<bool> = (0..gs.len()).map(|b| m.contains(&Some(b))).collect();
                    let fns = (0..gs.len()).filter(|&b| !matched[b] && gts[gs[b]].level <= *level as u8).count() as i64;
                    assert_eq!(got.tps, tps, "frame {f} subset {si} cutoff {ci}: weight {weight}");
                    assert_eq!(got.fps, ps.len() as i64 - tps);
                    // FN can differ only through ties between equal-weight matchings; none here.
                    assert_eq!(got.fns, fns);
                }
            }
        }
    }
    assert!(contested > 10, "the random frames must exercise multi-box components ({contested})");
}

/// `cargo test --release --lib eval::waymo::tests::timing -- --ignored --nocapture`
#[test]
#[ignore]
fn timing_2000_frames_of_50_objects() {
    let mut rng = Rng::new(5);
    let mut gt = Vec::new();
    let mut pr = Vec::new();
    for f in 0..2000 {
        let (g, p) = random_frame(&mut rng, 50, &format!("segment-{}", f / 200), f as i64);
        gt.extend(g);
        pr.extend(p);
    }
    let t = std::time::Instant::now();
    let m = evaluate(&gt, &pr, &WaymoConfig::default()).unwrap();
    let dt = t.elapsed();
    eprintln!("waymo eval: {} GT, {} predictions, {} frames: {:.3} s", gt.len(), pr.len(), m.num_frames, dt.as_secs_f64());
    eprint!("{}", m.render());
    assert_eq!(m.num_frames, 2000);
}
