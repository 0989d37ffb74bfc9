//! The devkit's `add_center_dist` and `filter_eval_boxes`, applied identically to ground truth and
//! predictions, in this order per sample:
//!
//! 1. `ego_translation = translation − ego_pose.translation` (global frame); keep a box only if its xy
//!    norm (`ego_dist`) is **strictly below** the class range.
//! 2. Drop boxes with `num_pts == 0` (predictions carry −1 and are never dropped here).
//! 3. Bike-rack filter: drop `bicycle` / `motorcycle` boxes whose **centre** lies inside any of the
//!    sample's `static_object.bicycle_rack` boxes, tested like nuScenes' `points_in_box`: the centre is
//!    projected on the three edges leaving corner 0 (front-left-top) of the rack box and must fall
//!    within each edge, bounds inclusive (full 3-D, rotation from the quaternion).
use super::{DetectionConfig, EvalBox, EvalBoxes, RackBox, SampleInfo};
use crate::data::classes::DetClass;
use crate::geom::transform::{dot, sub, Quat, Vec3};
use std::collections::BTreeMap;

/// nuScenes `points_in_box(box, point)` for one point.
pub fn point_in_rack(rack: &RackBox, p: Vec3) -> bool {
    let [w, l, h] = rack.size;
    let m = Quat::from_wxyz(rack.rotation).to_mat();
    // Corners 0 (l/2, w/2, h/2), 4 (-l/2, w/2, h/2), 1 (l/2, -w/2, h/2), 3 (l/2, w/2, -h/2) in the
    // box frame, rotated and translated.
    let corner = |x: f64, y: f64, z: f64| -> Vec3 {
        let r = [
            m[0][0] * x + m[0][1] * y + m[0][2] * z,
            m[1][0] * x + m[1][1] * y + m[1][2] * z,
            m[2][0] * x + m[2][1] * y + m[2][2] * z,
        ];
        [r[0] + rack.translation[0], r[1] + rack.translation[1], r[2] + rack.translation[2]]
    };
    let p1 = corner(l / 2.0, w / 2.0, h / 2.0);
    let px = corner(-l / 2.0, w / 2.0, h / 2.0);
    let py = corner(l / 2.0, -w / 2.0, h / 2.0);
    let pz = corner(l / 2.0, w / 2.0, -h / 2.0);
    let (i, j, k) = (sub(px, p1), sub(py, p1), sub(pz, p1));
    let v = sub(p, p1);
    let (iv, jv, kv) = (dot(i, v), dot(j, v), dot(k, v));
    (0.0..=dot(i, i)).contains(&iv) && (0.0..=dot(j, j)).contains(&jv) && (0.0..=dot(k, k)).contains(&kv)
}

/// Counts of boxes after each filter stage (the devkit prints these when verbose).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FilterStats {
    pub total: usize,
    pub after_distance: usize,
    pub after_points: usize,
    pub after_bike_racks: usize,
}

/// Set `ego_translation` of every box from its sample's ego position. Samples missing from `info`
/// are left unchanged (the caller checks the sample sets first).
pub fn add_center_dist(boxes: &mut EvalBoxes, info: &BTreeMap<String, SampleInfo>) {
    for (token, list) in boxes.iter_mut() {
        if let Some(s) = info.get(token) {
            for b in list.iter_mut() {
                b.ego_translation = sub(b.translation, s.ego_translation);
            }
        }
    }
}

/// Apply the three filters (after [`add_center_dist`]); consumes the boxes.
pub fn filter_eval_boxes(
    boxes: EvalBoxes,
    info: &BTreeMap<String, SampleInfo>,
    cfg: &DetectionConfig,
) -> (EvalBoxes, FilterStats) {
    let mut stats = FilterStats::default();
    let mut out = EvalBoxes::new();
    let no_racks: Vec<RackBox> = Vec::new();
    for (token, list) in boxes {
        stats.total += list.len();
        let in_range: Vec<EvalBox> = list.into_iter().filter(|b| b.ego_dist() < cfg.range(b.detection_name)).collect();
        stats.after_distance += in_range.len();
        let with_points: Vec<EvalBox> = in_range.into_iter().filter(|b| b.num_pts != 0).collect();
        stats.after_points += with_points.len();
        let racks = info.get(&token).map(|s| &s.bike_racks).unwrap_or(&no_racks);
        let kept: Vec<EvalBox> = with_points
            .into_iter()
            .filter(|b| {
                !matches!(b.detection_name, DetClass::Bicycle | DetClass::Motorcycle)
                    || !racks.iter().any(|r| point_in_rack(r, b.translation))
            })
            .collect();
        stats.after_bike_racks += kept.len();
        out.insert(token, kept);
    }
    (out, stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(class: DetClass, xyz: Vec3, num_pts: i64) -> EvalBox {
        EvalBox {
            sample_token: "s".into(),
            translation: xyz,
            size: [1.0, 2.0, 1.5],
            rotation: [1.0, 0.0, 0.0, 0.0],
            velocity: [0.0, 0.0],
            ego_translation: [0.0; 3],
            num_pts,
            detection_name: class,
            detection_score: -1.0,
            attribute_name: String::new(),
            visibility: None,
        }
    }

    #[test]
    fn rack_test_is_inclusive_and_rotated() {
        // A 2 m long (along its heading), 1 m wide, 1 m high rack turned 90 degrees: its long side
        // runs along global y.
        let rack = RackBox {
            translation: [10.0, 0.0, 0.0],
            size: [1.0, 2.0, 1.0],
            rotation: Quat::from_yaw(std::f64::consts::FRAC_PI_2).to_wxyz(),
        };
        assert!(point_in_rack(&rack, [10.0, 0.9, 0.0]));
        assert!(!point_in_rack(&rack, [10.9, 0.0, 0.0]));
        assert!(!point_in_rack(&rack, [10.0, 0.0, 0.6]));
        // On a face, exactly (axis-aligned rack so the arithmetic is exact).
        let aligned = RackBox { translation: [0.0, 0.0, 0.0], size: [1.0, 2.0, 1.0], rotation: [1.0, 0.0, 0.0, 0.0] };
        assert!(point_in_rack(&aligned, [1.0, 0.5, 0.5]));
        assert!(!point_in_rack(&aligned, [1.0 + 1e-9, 0.0, 0.0]));
    }

    #[test]
    fn range_points_and_bike_rack_filters() {
        let mut info = BTreeMap::new();
        let rack = RackBox { translation: [105.0, 200.0, 0.0], size: [2.0, 4.0, 2.0], rotation: [1.0, 0.0, 0.0, 0.0] };
        info.insert("s".to_string(), SampleInfo { ego_translation: [100.0, 200.0, 5.0], bike_racks: vec![rack] });
        let mut boxes = EvalBoxes::new();
        boxes.insert(
            "s".into(),
            vec![
                b(DetClass::Car, [149.9, 200.0, 0.0], 5),        // 49.9 m: kept
                b(DetClass::Car, [150.0, 200.0, 0.0], 5),        // exactly 50 m: dropped (strict <)
                b(DetClass::Pedestrian, [100.0, 241.0, 0.0], 5), // 41 m > 40: dropped
                b(DetClass::Barrier, [100.0, 229.0, 90.0], 5),   // z is ignored: kept
                b(DetClass::Car, [110.0, 200.0, 0.0], 0),        // zero points: dropped
                b(DetClass::Car, [110.0, 201.0, 0.0], -1),       // prediction-style -1: kept
                b(DetClass::Bicycle, [105.5, 200.0, 0.0], 3),    // inside the rack: dropped
                b(DetClass::Motorcycle, [105.0, 201.0, 0.0], 3), // inside the rack: dropped
                b(DetClass::Bicycle, [108.0, 200.0, 0.0], 3),    // outside the rack: kept
                b(DetClass::Car, [105.0, 200.0, 0.0], 3),        // a car in the rack is not affected
            ],
        );
        add_center_dist(&mut boxes, &info);
        assert_eq!(boxes["s"][0].ego_translation[2], -5.0);
        assert!((boxes["s"][0].ego_dist() - 49.9).abs() < 1e-9);
        let (out, stats) = filter_eval_boxes(boxes, &info, &DetectionConfig::default());
        let kept: Vec<Vec3> = out["s"].iter().map(|b| b.translation).collect();
        assert_eq!(
            kept,
            vec![[149.9, 200.0, 0.0], [100.0, 229.0, 90.0], [110.0, 201.0, 0.0], [108.0, 200.0, 0.0], [105.0, 200.0, 0.0]]
        );
        assert_eq!(stats, FilterStats { total: 10, after_distance: 8, after_points: 7, after_bike_racks: 5 });
    }
}
