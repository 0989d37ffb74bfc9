//! Cross-check against Waymo's own implementation: `testdata/` holds seeded random frames (all four
//! types, random point counts and difficulty labels, noisy, duplicated, flipped, mistyped, missing and
//! false predictions) and the AP / APH that Waymo's detection-metrics op
//! (`waymo-open-dataset-tf-2-12-0` 1.6.7, the C++ `ComputeDetectionMetrics`) computed for them with
//! the `compute_detection_metrics_main` configuration (`testdata/make_waymo_fixture.py` made both).
//! Every breakdown's AP and APH must be the same `float`, bit for bit.
use super::*;
use serde::Deserialize;
use std::path::PathBuf;

fn testdata(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src/eval/waymo/testdata").join(name)
}

#[derive(Deserialize)]
struct RawObj {
    context: String,
    timestamp: i64,
    #[serde(rename = "type")]
    ty: i32,
    #[serde(rename = "box")]
    bbox: [f64; 7],
    score: f64,
    points: i32,
    difficulty: i32,
}

#[derive(Deserialize)]
struct Scenario {
    gt: Vec<RawObj>,
    pred: Vec<RawObj>,
}

fn convert(v: Vec<RawObj>) -> Vec<WaymoEvalBox> {
    // Every number is a float32 value written as its shortest decimal.
    let f = |x: f64| x as f32 as f64;
    v.into_iter()
        .map(|o| WaymoEvalBox {
            context_name: o.context,
            timestamp_micros: o.timestamp,
            object_type: WaymoType::from_i32(o.ty).unwrap(),
            bbox: Box3d::new(
                [f(o.bbox[0]), f(o.bbox[1]), f(o.bbox[2])],
                [f(o.bbox[3]), f(o.bbox[4]), f(o.bbox[5])],
                f(o.bbox[6]),
            ),
            score: o.score as f32,
            num_lidar_points_in_box: o.points,
            detection_difficulty_level: o.difficulty,
        })
        .collect()
}

#[test]
fn matches_waymo_detection_metrics_op() {
    let sc: Scenario = serde_json::from_slice(&std::fs::read(testdata("scenario.json")).unwrap()).unwrap();
    let expected: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&std::fs::read(testdata("expected.json")).unwrap()).unwrap();
    let (gt, pred) = (convert(sc.gt), convert(sc.pred));
    let m = evaluate(&gt, &pred, &WaymoConfig::default()).unwrap();
    let names: Vec<&String> = expected.keys().collect();
    let mut ours: Vec<&String> = m.breakdowns.iter().map(|b| &b.name).collect();
    ours.sort();
    assert_eq!(ours, names, "breakdown names");
    let mut nonzero = 0;
    for b in &m.breakdowns {
        let e = expected[&b.name].as_array().unwrap();
        let (ea, eh) = (e[0].as_f64().unwrap(), e[1].as_f64().unwrap());
        assert!(b.map == ea as f32, "{}: mAP ours {} waymo {ea}", b.name, b.map);
        assert!(b.maph == eh as f32, "{}: mAPH ours {} waymo {eh}", b.name, b.maph);
        nonzero += (ea > 0.0) as usize;
    }
    assert!(nonzero >= 20, "the fixture should exercise most breakdowns ({nonzero} non-zero)");
}
