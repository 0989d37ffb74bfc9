//! `probe --task semseg` / `finetune --task semseg` end to end on the small synthetic world: every
//! val keyframe gets a prediction file in the devkit's layout with one label 1–16 for every file
//! point (those outside the crop included), the metrics file is `eval lidarseg`'s, the probe leaves
//! the encoder untouched and the fine-tune moves it.
mod common;

use ghostpoint::data::nuscenes::db::NuScenesDb;
use std::collections::BTreeMap;
use std::path::Path;

/// `PROTOCOL --task TASK --config configs/seg/tiny.yaml RUN_FLAG RUN` on the small world with
/// `steps` steps and the `extra` overrides; requires success.
fn seg(protocol: &str, task: &str, root: &Path, run_flag: &str, run: &Path, steps: u64, extra: &[&str]) -> std::process::Output {
    let mut args: Vec<String> = [protocol, "--task", task, "--config", concat!(env!("CARGO_MANIFEST_DIR"), "/configs/seg/tiny.yaml"), run_flag]
        .map(String::from)
        .to_vec();
    args.push(run.display().to_string());
    let mut sets = common::small_world_sets(root);
    sets.extend([format!("optim.max_steps={steps}"), "threads=1".into(), "loader.workers=1".into()]);
    for s in sets.iter().map(String::as_str).chain(extra.iter().copied()) {
        args.push("--set".into());
        args.push(s.into());
    }
    common::gp_ok(&args)
}

fn semseg(protocol: &str, root: &Path, run: &Path, steps: u64, extra: &[&str]) {
    seg(protocol, "semseg", root, "--run-dir", run, steps, extra);
}

fn encoder_tensors(run: &Path) -> BTreeMap<String, Vec<f32>> {
    let file = common::checkpoint_file(run, "LATEST", "model.safetensors");
    tch::Tensor::read_safetensors(&file)
        .unwrap()
        .into_iter()
        .filter(|(k, _)| k.starts_with("encoder."))
        .map(|(k, t)| (k, Vec::<f32>::try_from(t.to_kind(tch::Kind::Float).flatten(0, -1)).unwrap()))
        .collect()
}

#[test]
fn semseg_probe_predicts_every_point_and_keeps_the_encoder() {
    let root = common::small_world();
    let dir = common::scratch("seg-probe");
    // A crop of ±12 m: many points lie outside it and must still be labelled.
    let crop = "range=[-12.0, -12.0, -5.0, 12.0, 12.0, 3.0]";
    semseg("probe", &root, &dir.join("p1"), 1, &[crop]);
    semseg("probe", &root, &dir.join("p3"), 3, &[crop]);

    let db = NuScenesDb::load(&root, "v1.0-synth").unwrap();
    let preds = dir.join("p3/eval/predictions/lidarseg/val");
    let mut outside = 0usize;
    for si in db.split_samples("val").unwrap() {
        let sd = db.lidar_of(si).unwrap();
        let labels = std::fs::read(preds.join(format!("{}_lidarseg.bin", sd.token))).unwrap();
        let raw = std::fs::read(root.join(&sd.filename)).unwrap();
        assert_eq!(labels.len() * 20, raw.len(), "one label a point of {}", sd.filename);
        assert!(labels.iter().all(|&l| (1..=16).contains(&l)));
        outside += raw
            .chunks_exact(20)
            .filter(|c| {
                let f = |o: usize| f32::from_le_bytes(c[o..o + 4].try_into().unwrap());
                f(0).abs() > 12.0 || f(4).abs() > 12.0
            })
            .count();
    }
    assert!(outside > 100, "the crop should leave points outside ({outside})");
    // The metrics are `eval lidarseg`'s on those files.
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("p3/eval/lidarseg_metrics.json")).unwrap()).unwrap();
    let miou = m["miou"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&miou), "{m}");
    let out = dir.join("re-eval");
    common::gp_ok(&[
        "eval",
        "lidarseg",
        "--dataroot",
        root.to_str().unwrap(),
        "--version",
        "v1.0-synth",
        "--split",
        "val",
        "--predictions",
        dir.join("p3/eval/predictions").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let again: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("lidarseg_metrics.json")).unwrap()).unwrap();
    assert_eq!(again["miou"], m["miou"]);
    // Frozen: after 1 and 3 steps from the same seed the encoder is the same bit for bit, and the
    // steps were taken (the head moved).
    let (e1, e3) = (encoder_tensors(&dir.join("p1")), encoder_tensors(&dir.join("p3")));
    assert!(!e1.is_empty());
    assert_eq!(e1, e3);
    let rows = std::fs::read_to_string(dir.join("p3/metrics.jsonl")).unwrap();
    assert_eq!(rows.lines().count(), 3);
    assert!(rows.lines().all(|l| l.contains("\"loss.lovasz\"") && l.contains("\"accuracy\"")));
    let subset: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("p3/label_subset.json")).unwrap()).unwrap();
    assert_eq!(subset["count"], subset["of"], "label_fraction 1 labels every training keyframe");
}

#[test]
fn semseg_finetune_trains_the_encoder() {
    let root = common::small_world();
    let dir = common::scratch("seg-finetune");
    semseg("probe", &root, &dir.join("probe"), 2, &["head={type: decoder, hidden: 32}"]);
    semseg("finetune", &root, &dir.join("ft"), 2, &["head={type: decoder, hidden: 32}"]);
    let (p, f) = (encoder_tensors(&dir.join("probe")), encoder_tensors(&dir.join("ft")));
    assert_eq!(p.keys().collect::<Vec<_>>(), f.keys().collect::<Vec<_>>());
    let moved = p.iter().filter(|(k, v)| f[*k] != **v).count();
    assert!(moved > p.len() / 2, "{moved} of {} encoder tensors moved", p.len());
    assert!(dir.join("ft/eval/lidarseg_metrics.json").exists());
    // --resume continues the run from its last checkpoint (max_steps may only rise).
    let out = seg("finetune", "semseg", &root, "--resume", &dir.join("ft"), 3, &["head={type: decoder, hidden: 32}"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming from"), "{}", String::from_utf8_lossy(&out.stderr));
    let rows = std::fs::read_to_string(dir.join("ft/metrics.jsonl")).unwrap();
    let steps: Vec<u64> = rows.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, vec![1, 2, 3]);
    assert!(std::fs::read_to_string(dir.join("ft/resumes.jsonl")).unwrap().contains("max_steps"));
}

#[test]
fn panoptic_probe_writes_both_layouts_with_stuff_as_instance_zero() {
    let root = common::small_world();
    let dir = common::scratch("pan-probe");
    let run = dir.join("pan");
    seg("probe", "panoptic", &root, "--run-dir", &run, 3, &[]);
    let rows = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    assert!(rows.lines().all(|l| l.contains("\"loss.offset\"")), "{rows}");
    let db = NuScenesDb::load(&root, "v1.0-synth").unwrap();
    let mut things = 0usize;
    for si in db.split_samples("val").unwrap() {
        let sd = db.lidar_of(si).unwrap();
        let n = std::fs::metadata(root.join(&sd.filename)).unwrap().len() as usize / 20;
        let sem = std::fs::read(run.join(format!("eval/predictions/lidarseg/val/{}_lidarseg.bin", sd.token))).unwrap();
        let pan = ghostpoint::util::npz::read_npz_u16(&run.join(format!("eval/predictions/panoptic/val/{}_panoptic.npz", sd.token))).unwrap();
        assert_eq!((sem.len(), pan.len()), (n, n));
        for (&c, &v) in sem.iter().zip(&pan) {
            // The panoptic class is the semantic prediction; stuff has instance 0, things one ≥ 1
            // (but for those beyond a scan's 999 instances, which a barely trained offset head can
            // make by scattering the centres).
            assert_eq!((v / 1000) as u8, c);
            if !ghostpoint::data::classes::lidarseg_is_thing(c) {
                assert_eq!(v % 1000, 0, "value {v}");
            } else if v % 1000 > 0 {
                things += 1;
            }
        }
    }
    assert!(things > 0);
    for f in ["lidarseg_metrics.json", "panoptic_metrics.json"] {
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("eval").join(f)).unwrap()).unwrap();
        assert!(m["meta"]["keyframes"].as_u64().unwrap() > 0, "{f}");
    }

    // `predict` with the run: the same checkpoint labels the same keyframes, so its files are the
    // run's own validation files byte for byte, with the devkit's submission.json beside them, and
    // `eval panoptic` scores them to the run's metrics.
    let out = dir.join("predicted");
    let root_s = root.display().to_string();
    let args = ["predict", "--checkpoint", run.to_str().unwrap(), "--input", &root_s, "--split", "val", "--device", "cpu", "--out", out.to_str().unwrap()];
    let said = common::gp_ok(&args.map(String::from));
    assert!(String::from_utf8_lossy(&said.stdout).contains("panoptic labels for every point of 4 keyframes"), "{said:?}");
    for layout in ["lidarseg", "panoptic"] {
        let names = |d: &Path| -> Vec<(String, Vec<u8>)> {
            let mut v: Vec<_> = std::fs::read_dir(d).unwrap().map(|e| e.unwrap().path()).collect();
            v.sort();
            v.into_iter().map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap())).collect()
        };
        let (mine, theirs) = (names(&out.join(layout).join("val")), names(&run.join("eval/predictions").join(layout).join("val")));
        assert_eq!(mine.len(), 4);
        assert!(mine == theirs, "{layout}: predict's files differ from the run's validation files");
    }
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("val/submission.json")).unwrap()).unwrap();
    assert_eq!((meta["meta"]["use_lidar"].as_bool(), meta["meta"]["task"].as_str()), (Some(true), Some("segmentation")));
    let scored = dir.join("scored");
    common::gp_ok(&["eval", "panoptic", "--dataroot", &root_s, "--version", "v1.0-synth", "--split", "val", "--predictions", out.to_str().unwrap(), "--out", scored.to_str().unwrap()].map(String::from));
    let pq = |p: &Path| -> serde_json::Value { serde_json::from_slice::<serde_json::Value>(&std::fs::read(p).unwrap()).unwrap()["segmentation"]["all"].clone() };
    assert_eq!(pq(&scored.join("panoptic_metrics.json")), pq(&run.join("eval/panoptic_metrics.json")));
    // A file name where a folder is due, and a corruption (a detection-only option), are refused.
    let mut bad = args.map(String::from).to_vec();
    *bad.last_mut().unwrap() = dir.join("x.json").display().to_string();
    let e = common::gp_output(&bad);
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("give --out a folder"), "{e:?}");
    let mut bad = args.map(String::from).to_vec();
    bad.extend(["--corrupt".to_string(), "fog:1".into()]);
    let e = common::gp_output(&bad);
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("--corrupt"), "{e:?}");
}

/// A detection config given to a segmentation task, or the reverse, is refused (exit 2) by name.
#[test]
fn the_wrong_kind_of_config_is_named() {
    let dir = common::scratch("seg-wrong-config");
    let run = dir.join("run");
    let det = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml");
    let seg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/seg/tiny.yaml");
    for (args, want) in [
        (vec!["probe", "--task", "panoptic", "--config", det], "takes a segmentation config"),
        (vec!["finetune", "--config", seg], "add --task semseg or --task panoptic"),
    ] {
        let mut a: Vec<&str> = args.clone();
        a.extend(["--run-dir", run.to_str().unwrap()]);
        let o = common::gp_output(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    assert!(!run.join("config.yaml").exists());
}
