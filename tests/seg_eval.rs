//! `ghostpoint eval lidarseg` / `eval panoptic` end to end on the small synthetic world: predictions
//! equal to the ground truth score 1 on every class that occurs (so mIoU is 1 and PQ is the share of
//! the 16 classes that occur, as the devkit's means include empty classes as 0), and every kind of bad
//! submission is refused with the file and the rule named.
mod common;

use ghostpoint::data::classes::lidarseg_class;
use ghostpoint::data::nuscenes::db::NuScenesDb;
use ghostpoint::util::npz::{npz_u16, read_npz_u16};
use std::path::{Path, PathBuf};

const SPLIT: &str = "val";

struct Keyframe {
    sd: String,
    /// Challenge class a point, from the fine lidarseg labels.
    sem: Vec<u8>,
    /// Fine panoptic value a point.
    pan: Vec<u16>,
}

fn keyframes(root: &Path) -> (NuScenesDb, Vec<Keyframe>) {
    let db = NuScenesDb::load(root, "v1.0-synth").unwrap();
    let fine: Vec<u8> = (0..32).map(|i| lidarseg_class(ghostpoint::data::classes::NUSCENES_CATEGORIES[i].0).unwrap()).collect();
    let mut out = Vec::new();
    for si in db.split_samples(SPLIT).unwrap() {
        let sd = db.lidar_of(si).unwrap().token.clone();
        let seg = std::fs::read(root.join(&db.lidarseg[db.lidarseg_by_sd[&sd]].filename)).unwrap();
        let pan = read_npz_u16(&root.join(&db.panoptic[db.panoptic_by_sd[&sd]].filename)).unwrap();
        out.push(Keyframe { sd, sem: seg.iter().map(|&l| fine[l as usize]).collect(), pan });
    }
    (db, out)
}

/// Perfect predictions in the official layout: ignore points take class 1 (they are not scored).
fn write_perfect(dir: &Path, frames: &[Keyframe]) {
    let fine: Vec<u8> = (0..32).map(|i| lidarseg_class(ghostpoint::data::classes::NUSCENES_CATEGORIES[i].0).unwrap()).collect();
    std::fs::create_dir_all(dir.join("lidarseg").join(SPLIT)).unwrap();
    std::fs::create_dir_all(dir.join("panoptic").join(SPLIT)).unwrap();
    for f in frames {
        let sem: Vec<u8> = f.sem.iter().map(|&c| c.max(1)).collect();
        std::fs::write(dir.join(format!("lidarseg/{SPLIT}/{}_lidarseg.bin", f.sd)), &sem).unwrap();
        let pan: Vec<u16> = f
            .pan
            .iter()
            .map(|&v| {
                let c = fine[(v / 1000) as usize].max(1) as u16;
                c * 1000 + v % 1000
            })
            .collect();
        std::fs::write(dir.join(format!("panoptic/{SPLIT}/{}_panoptic.npz", f.sd)), npz_u16(&pan).unwrap()).unwrap();
    }
}

fn eval(kind: &str, root: &Path, preds: &Path, out: &Path) -> std::process::Output {
    common::gp_output(&[
        "eval",
        kind,
        "--dataroot",
        root.to_str().unwrap(),
        "--version",
        "v1.0-synth",
        "--split",
        SPLIT,
        "--predictions",
        preds.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
}

fn read_json(p: PathBuf) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

#[test]
fn perfect_predictions_score_one_on_every_class_that_occurs() {
    let root = common::small_world();
    let dir = common::scratch("seg-eval-perfect");
    let (_, frames) = keyframes(&root);
    assert!(!frames.is_empty());
    write_perfect(&dir.join("preds"), &frames);
    let out = dir.join("out");
    for kind in ["lidarseg", "panoptic"] {
        let o = eval(kind, &root, &dir.join("preds"), &out);
        assert!(o.status.success(), "{kind}: {}", String::from_utf8_lossy(&o.stderr));
    }
    let occurs: Vec<bool> = (0..17u8).map(|c| frames.iter().any(|f| f.sem.contains(&c))).collect();
    let n_occur = occurs[1..].iter().filter(|&&b| b).count();
    assert!(n_occur >= 6, "the world has only {n_occur} classes");

    let ls = read_json(out.join("lidarseg_metrics.json"));
    assert_eq!(ls["miou"].as_f64(), Some(1.0));
    assert_eq!(ls["freq_weighted_iou"].as_f64(), Some(1.0));
    assert!(ls["iou_per_class"]["ignore"].is_null());
    for (c, name) in ghostpoint::data::classes::LIDARSEG_CLASSES.iter().enumerate().skip(1) {
        let v = &ls["iou_per_class"][name];
        // A class that never occurs is NaN (null) in the devkit: neither ground truth nor prediction.
        assert_eq!(v.as_f64().is_some(), occurs[c], "{name}: {v}");
    }
    assert_eq!(ls["meta"]["keyframes"].as_u64(), Some(frames.len() as u64));

    // Panoptic: the classes of the panoptic ground truth (its fine class merged) that occur.
    let pan_occurs: Vec<bool> = (0..17u8)
        .map(|c| {
            frames.iter().any(|f| {
                f.pan.iter().any(|&v| lidarseg_class(ghostpoint::data::classes::NUSCENES_CATEGORIES[(v / 1000) as usize].0) == Some(c))
            })
        })
        .collect();
    let n_pan = pan_occurs[1..].iter().filter(|&&b| b).count() as f64;
    let pq = read_json(out.join("panoptic_metrics.json"));
    let all = &pq["segmentation"]["all"];
    for key in ["PQ", "SQ", "RQ", "mIoU", "PQ_dagger"] {
        let v = all[key].as_f64().unwrap();
        assert!((v - n_pan / 16.0).abs() < 1e-12, "{key} {v} vs {n_pan}/16");
    }
    assert_eq!(pq["segmentation"]["car"]["PQ"].as_f64(), Some(1.0));
    assert!(pq["groups"]["things"]["PQ"].is_number() && pq["groups"]["stuff"]["mIoU"].is_number());
    // The devkit's key order: all, ignore, then the classes by index; our groups and meta after.
    let text = std::fs::read_to_string(out.join("panoptic_metrics.json")).unwrap();
    let at = |k: &str| text.find(&format!("\"{k}\": {{")).unwrap_or_else(|| panic!("{k}"));
    let order = ["segmentation", "all", "ignore", "barrier", "bicycle", "car", "vegetation", "groups", "meta"];
    assert!(order.windows(2).all(|w| at(w[0]) < at(w[1])), "{text}");
    let text = std::fs::read_to_string(out.join("lidarseg_metrics.json")).unwrap();
    let at = |k: &str| text.find(&format!("\"{k}\"")).unwrap_or_else(|| panic!("{k}"));
    let order = ["iou_per_class", "ignore", "barrier", "vegetation", "miou", "freq_weighted_iou", "meta"];
    assert!(order.windows(2).all(|w| at(w[0]) < at(w[1])), "{text}");
}

/// Each broken submission fails with a message naming the file and the rule, and writes no metrics.
#[test]
fn bad_submissions_are_refused_by_file_and_rule() {
    let root = common::small_world();
    let dir = common::scratch("seg-eval-bad");
    let (_, frames) = keyframes(&root);
    let f0 = &frames[0];
    let case = |name: &str, kind: &str, spoil: &dyn Fn(&Path), want: &[&str]| {
        let preds = dir.join(name);
        write_perfect(&preds, &frames);
        spoil(&preds);
        let out = dir.join(format!("{name}-out"));
        let o = eval(kind, &root, &preds, &out);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name} was accepted");
        for w in want {
            assert!(err.contains(w), "{name}: '{w}' not in: {err}");
        }
        assert!(!out.join(format!("{kind}_metrics.json")).exists(), "{name} wrote metrics");
    };
    let bin = |p: &Path| p.join(format!("lidarseg/{SPLIT}/{}_lidarseg.bin", f0.sd));
    let npz = |p: &Path| p.join(format!("panoptic/{SPLIT}/{}_panoptic.npz", f0.sd));
    case("missing", "lidarseg", &|p| std::fs::remove_file(bin(p)).unwrap(), &[&format!("{}_lidarseg.bin", f0.sd), "does not exist"]);
    case(
        "short",
        "lidarseg",
        &|p| std::fs::write(bin(p), vec![1u8; f0.sem.len() - 1]).unwrap(),
        &[&format!("{} predictions", f0.sem.len() - 1), &format!("has {} points", f0.sem.len())],
    );
    case("zero-label", "lidarseg", &|p| std::fs::write(bin(p), vec![0u8; f0.sem.len()]).unwrap(), &["label 0", "1–16"]);
    case("label-17", "lidarseg", &|p| std::fs::write(bin(p), vec![17u8; f0.sem.len()]).unwrap(), &["label 17", "1–16"]);
    case(
        "fine-classes",
        "panoptic",
        &|p| std::fs::write(npz(p), npz_u16(&f0.pan.iter().map(|&v| v.max(17000)).collect::<Vec<_>>()).unwrap()).unwrap(),
        &["_panoptic.npz", "has class", "not the 32 fine classes"],
    );
    case(
        "panoptic-short",
        "panoptic",
        &|p| std::fs::write(npz(p), npz_u16(&vec![1000u16; 3]).unwrap()).unwrap(),
        &["3 predictions", "_panoptic.npz"],
    );
    case("not-npz", "panoptic", &|p| std::fs::write(npz(p), b"not a zip").unwrap(), &["_panoptic.npz"]);
    let meta = |p: &Path, body: &str| {
        std::fs::create_dir_all(p.join(SPLIT)).unwrap();
        std::fs::write(p.join(SPLIT).join("submission.json"), body).unwrap();
    };
    case(
        "meta-flag",
        "lidarseg",
        &|p| meta(p, r#"{"meta": {"use_camera": "no", "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false}}"#),
        &["submission.json", "meta.use_camera must be a bool"],
    );
    case(
        "meta-tracking",
        "panoptic",
        &|p| {
            meta(
                p,
                r#"{"meta": {"task": "tracking", "use_camera": false, "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false}}"#,
            )
        },
        &["submission.json", "tracking", "not implemented"],
    );
    // A valid submission.json is read and accepted.
    let preds = dir.join("meta-ok");
    write_perfect(&preds, &frames);
    meta(&preds, r#"{"meta": {"task": "segmentation", "use_camera": false, "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false}}"#);
    let o = eval("panoptic", &root, &preds, &dir.join("meta-ok-out"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}
