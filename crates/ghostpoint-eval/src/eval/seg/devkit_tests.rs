//! Cross-check against the official nuscenes-devkit 1.2.0: `testdata/` holds a seeded scenario (12
//! keyframes in 2 scenes, 32-class ground truth with noise, ignore-mapped categories and void points,
//! thing instances of every size about the 15-point rule, a keyframe that is all ignore and one without
//! things; predictions with wrong classes, merged, split, relabelled, missed and invented instances)
//! and what the devkit's own `LidarSegEval.evaluate` and `NuScenesPanopticEval.evaluate` produced for
//! it from the files in the official layouts (`testdata/make_devkit_fixture.py` made them).
use super::lidarseg::{ConfusionMatrix, N};
use super::panoptic::{PanopticAccumulator, PanopticScan, MIN_INST_POINTS};
use crate::data::classes::{lidarseg_class, LIDARSEG_CLASSES, NUSCENES_CATEGORIES};
use crate::eval::pyjson::sanitize_python_json;
use serde::Deserialize;
use std::path::PathBuf;

fn testdata(name: &str) -> serde_json::Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src/eval/seg/testdata").join(name);
    let bytes = std::fs::read(&path).unwrap();
    serde_json::from_slice(&sanitize_python_json(&bytes).unwrap()).unwrap()
}

#[derive(Deserialize)]
struct Sample {
    gt_lidarseg: Vec<u8>,
    gt_panoptic: Vec<u32>,
    pred_lidarseg: Vec<u8>,
    pred_panoptic: Vec<u32>,
}

fn samples() -> Vec<Sample> {
    serde_json::from_value(testdata("scenario.json")["samples"].clone()).unwrap()
}

/// The official fine index → challenge class.
fn merge(fine: u32) -> u8 {
    lidarseg_class(NUSCENES_CATEGORIES[fine as usize].0).unwrap()
}

/// Equal to 1e-12, NaN (the devkit's JSON null / NaN) only where the devkit has it.
fn close(name: &str, ours: f64, devkit: &serde_json::Value) {
    match devkit.as_f64() {
        Some(d) => assert!((ours - d).abs() <= 1e-12, "{name}: ours {ours}, devkit {d}"),
        None => assert!(ours.is_nan(), "{name}: ours {ours}, devkit {devkit}"),
    }
}

#[test]
fn lidarseg_matches_the_devkit() {
    let mut cm = ConfusionMatrix::default();
    for s in samples() {
        let gt: Vec<u8> = s.gt_lidarseg.iter().map(|&f| merge(f as u32)).collect();
        cm.update(&gt, &s.pred_lidarseg);
    }
    let m = cm.metrics();
    let want = testdata("expected_lidarseg.json");
    for (c, name) in LIDARSEG_CLASSES.iter().enumerate() {
        close(name, m.iou_per_class[c], &want["iou_per_class"][name]);
    }
    close("miou", m.miou, &want["miou"]);
    close("freq_weighted_iou", m.freq_weighted_iou, &want["freq_weighted_iou"]);
    assert!(m.iou_per_class[0].is_nan() && m.iou_per_class[1..].iter().all(|v| v.is_finite()));
}

#[test]
fn panoptic_matches_the_devkit() {
    let mut acc = PanopticAccumulator::new(MIN_INST_POINTS);
    for s in samples() {
        let gt_class: Vec<u8> = s.gt_panoptic.iter().map(|&v| merge(v / 1000)).collect();
        let pred_class: Vec<u8> = s.pred_panoptic.iter().map(|&v| (v / 1000) as u8).collect();
        acc.add(&PanopticScan {
            gt_class: &gt_class,
            gt_segment: &s.gt_panoptic,
            pred_class: &pred_class,
            pred_segment: &s.pred_panoptic,
        });
    }
    let m = acc.metrics();
    let ours = serde_json::to_value(m.file()).unwrap();
    let want = testdata("expected_panoptic.json");
    let (ours, want) = (&ours["segmentation"], &want["segmentation"]);
    // Same keys, every value to 1e-12.
    let keys = |v: &serde_json::Value| v.as_object().unwrap().keys().cloned().collect::<Vec<_>>();
    assert_eq!(keys(ours), keys(want));
    assert_eq!(keys(ours).len(), N + 1);
    for (k, entry) in want.as_object().unwrap() {
        assert_eq!(keys(&ours[k]), keys(entry), "{k}");
        for (f, v) in entry.as_object().unwrap() {
            close(&format!("{k}.{f}"), ours[k][f].as_f64().unwrap(), v);
        }
    }
    // And in the devkit's order (serde_json's map sorts, so compare the texts).
    let text = serde_json::to_string_pretty(&m.file()).unwrap();
    let devkit = std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src/eval/seg/testdata/expected_panoptic.json")).unwrap();
    let (ours, theirs) = (quoted_keys(&text), quoted_keys(&devkit));
    assert_eq!(ours[..theirs.len()], theirs[..]);
    assert_eq!(ours[theirs.len()], "groups");
    // The scenario exercises the rules: unmatched small segments, FPs and FNs in several classes.
    assert!(acc.fp.iter().sum::<u64>() >= 5 && acc.fn_.iter().sum::<u64>() >= 5);
    assert!(acc.tp.iter().skip(1).filter(|&&t| t > 0).count() >= 12);
}

/// Every `"key":` of a JSON text, in order.
fn quoted_keys(text: &str) -> Vec<String> {
    text.split('"').collect::<Vec<_>>().windows(2).filter(|w| w[1].trim_start().starts_with(':')).map(|w| w[0].to_string()).collect()
}
