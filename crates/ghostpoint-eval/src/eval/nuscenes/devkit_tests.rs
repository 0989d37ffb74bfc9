//! Cross-check against the official nuscenes-devkit 1.2.0: `testdata/` holds a seeded random scenario
//! (426 GT boxes in 30 samples with zero-point boxes, NaN velocities and bicycle racks; 411
//! predictions in shuffled sample order with two-decimal scores, so plenty of exact ties) and what
//! the devkit's own filtering and `DetectionEval.evaluate` produced for it
//! (`testdata/make_devkit_fixture.py` made them). Our evaluation must reproduce every number and
//! the `metrics_summary.json` text byte for byte (modulo the NaN token and `eval_time`).
use super::metrics::{details_json, summary_json};
use super::*;
use crate::eval::pyjson::sanitize_python_json;
use serde::Deserialize;
use std::path::PathBuf;

fn testdata(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src/eval/nuscenes/testdata").join(name)
}

#[derive(Deserialize)]
struct RawGt {
    sample_token: String,
    translation: [f64; 3],
    size: [f64; 3],
    rotation: [f64; 4],
    velocity: [Option<f64>; 2],
    num_pts: i64,
    detection_name: String,
    attribute_name: String,
}

#[derive(Deserialize)]
struct Scenario {
    samples: std::collections::BTreeMap<String, SampleInfo>,
    gt: std::collections::BTreeMap<String, Vec<RawGt>>,
}

fn load_scenario() -> GroundTruth {
    let bytes = std::fs::read(testdata("scenario.json")).unwrap();
    let sc: Scenario = serde_json::from_slice(&sanitize_python_json(&bytes).unwrap()).unwrap();
    let boxes = sc
        .gt
        .into_iter()
        .map(|(t, v)| {
            let v = v
                .into_iter()
                .map(|b| EvalBox {
                    sample_token: b.sample_token,
                    translation: b.translation,
                    size: b.size,
                    rotation: b.rotation,
                    velocity: b.velocity.map(|x| x.unwrap_or(f64::NAN)),
                    ego_translation: [0.0; 3],
                    num_pts: b.num_pts,
                    detection_name: DetClass::from_name(&b.detection_name).unwrap(),
                    detection_score: -1.0,
                    attribute_name: b.attribute_name,
                    visibility: None,
                })
                .collect();
            (t, v)
        })
        .collect();
    GroundTruth { samples: sc.samples, boxes }
}

fn assert_close(what: &str, ours: f64, theirs: &serde_json::Value) {
    match theirs.as_f64() {
        None => assert!(ours.is_nan() && theirs.is_null(), "{what}: ours {ours}, devkit {theirs}"),
        Some(t) => assert!((ours - t).abs() <= 1e-12 * t.abs().max(1.0), "{what}: ours {ours}, devkit {t}"),
    }
}

#[test]
fn matches_the_official_devkit() {
    let gt = load_scenario();
    let sub = load_results(testdata("results.json"), gt.samples.keys(), 500).unwrap();
    let mut ev = evaluate(&gt, &sub, &DetectionConfig::default()).unwrap();
    ev.metrics.eval_time = 0.0;
    let exp_text =
        String::from_utf8(sanitize_python_json(&std::fs::read(testdata("expected_summary.json")).unwrap()).unwrap().into_owned())
            .unwrap();
    let exp: serde_json::Value = serde_json::from_str(&exp_text).unwrap();
    let m = &ev.metrics;
    for (c, aps) in &m.label_aps {
        for (t, ap) in m.cfg.dist_ths.iter().zip(aps) {
            let key = crate::eval::pyjson::py_float_repr(*t);
            assert_close(&format!("AP {} @ {key}", c.name()), *ap, &exp["label_aps"][c.name()][&key]);
        }
    }
    for (c, errs) in &m.label_tp_errors {
        for t in TpMetric::ALL {
            assert_close(&format!("{} {}", c.name(), t.key()), errs[t.index()], &exp["label_tp_errors"][c.name()][t.key()]);
        }
    }
    assert_close("mAP", m.mean_ap(), &exp["mean_ap"]);
    assert_close("NDS", m.nd_score(), &exp["nd_score"]);
    for t in TpMetric::ALL {
        assert_close(t.key(), m.tp_errors()[t.index()], &exp["tp_errors"][t.key()]);
    }
    // Same file text: layout, key order and float formatting (the devkit writes NaN tokens, we write
    // null). Orientation errors may differ in the last bit or two: the devkit computes yaw through
    // pyquaternion's matrix product on BLAS, whose rounding depends on the BLAS build.
    let ours = String::from_utf8(summary_json(m, &ev.meta).unwrap()).unwrap();
    let (ol, el): (Vec<&str>, Vec<&str>) = (ours.lines().collect(), exp_text.lines().collect());
    assert_eq!(ol.len(), el.len(), "metrics_summary.json has a different number of lines");
    let mut inexact = 0;
    for (a, b) in ol.iter().zip(&el) {
        if a == b {
            continue;
        }
        let (ka, va) = a.rsplit_once(": ").unwrap_or((a, ""));
        let (kb, vb) = b.rsplit_once(": ").unwrap_or((b, ""));
        let num = |v: &str| v.trim_end_matches(',').parse::<f64>().ok();
        assert_eq!(ka, kb, "line differs: {a} vs {b}");
        match (num(va), num(vb)) {
            (Some(x), Some(y)) if (x - y).abs() <= 1e-14 * y.abs().max(1.0) => inexact += 1,
            _ => panic!("line differs: {a} vs {b}"),
        }
    }
    assert!(inexact <= 10, "{inexact} values differ in the last bits");
    // The curves of a few (class, threshold) pairs.
    let det: serde_json::Value = serde_json::from_slice(&details_json(&ev.details).unwrap()).unwrap();
    let exp_det: serde_json::Value =
        serde_json::from_slice(&sanitize_python_json(&std::fs::read(testdata("expected_details.json")).unwrap()).unwrap())
            .unwrap();
    for (key, curves) in exp_det.as_object().unwrap() {
        for (name, arr) in curves.as_object().unwrap() {
            let ours = det[key][name].as_array().unwrap();
            for (i, v) in arr.as_array().unwrap().iter().enumerate() {
                assert_close(&format!("{key} {name}[{i}]"), ours[i].as_f64().unwrap_or(f64::NAN), v);
            }
        }
    }
}

/// The fixture's two-decimal scores tie often; the devkit breaks ties by position in the results file.
/// Evaluating with the samples in token order instead changes the TP errors, so the agreement above
/// depends on keeping the file order.
#[test]
fn file_order_breaks_score_ties() {
    let gt = load_scenario();
    let sub = load_results(testdata("results.json"), gt.samples.keys(), 500).unwrap();
    let in_file_order = evaluate(&gt, &sub, &DetectionConfig::default()).unwrap();
    let sorted = Submission::new(sub.meta, sub.boxes.clone());
    assert_ne!(sorted.sample_order, sub.sample_order);
    let in_token_order = evaluate(&gt, &sorted, &DetectionConfig::default()).unwrap();
    assert_ne!(in_file_order.metrics.label_tp_errors, in_token_order.metrics.label_tp_errors);
}
