//! The binary end to end: `inspect` on every kind it knows, exit codes for usage, config and data
//! errors, and `synth` through its YAML config, `--set` and flags.
mod common;

use common::gp;

fn json_of(args: &[&str]) -> serde_json::Value {
    let out = gp().args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn inspect_json_kinds_and_fixed_keys_on_real_files() {
    let Some(shared) = common::shared("inspect_json_kinds_and_fixed_keys_on_real_files") else { return };
    let r = shared.join("data/real");
    let cases = [
        ("nuscenes/mmdet3d_demo/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin", "pcd_bin", 34_688),
        ("waymo/mmdet3d_tests/waymo_format/validation/val.tfrecord", "waymo_tfrecord", 0),
        ("waymo/mmdet3d_tests/waymo_format/gt.bin", "waymo_objects", 0),
        ("mcap/generated/nuscenes_demo_LIDAR_TOP_foxglove_PointCloud_protobuf_lz4.mcap", "mcap", 34_688),
    ];
    for (rel, kind, points) in cases {
        let p = r.join(rel);
        let v = json_of(&["inspect", p.to_str().unwrap(), "--json"]);
        assert_eq!(v["kind"], kind, "{rel}");
        assert_eq!(v["points"], points, "{rel}");
        for k in ["frames", "labels_by_type", "topics"] {
            assert!(v.get(k).is_some(), "{rel} lacks {k}");
        }
    }
    let v = json_of(&["inspect", r.join("waymo/mmdet3d_tests/waymo_format/validation/val.tfrecord").to_str().unwrap(), "--json"]);
    assert_eq!(v["labels_by_type"]["TYPE_SIGN"], 17);
}

#[test]
fn exit_codes() {
    let out = gp().args(["no-such-command"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = gp().args(["inspect", "/definitely/not/here"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/definitely/not/here"));
    let dir = common::scratch("cli-synth-bad");
    let out =
        gp().args(["synth", "--out", dir.to_str().unwrap(), "--version", "v1.0-x", "--set", "beam_drop=1.5"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("beam_drop"), "{}", String::from_utf8_lossy(&out.stderr));
    let cfg = dir.join("bad.yaml");
    std::fs::write(&cfg, "scenes: 1\nsceens_typo: 3\n").unwrap();
    let out = gp()
        .args(["synth", "--out", dir.to_str().unwrap(), "--version", "v1.0-x", "--config", cfg.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("sceens_typo"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = gp().args(["synth", "--out", dir.to_str().unwrap(), "--version", "v1.0-mini", "--scenes", "3"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "v1.0-mini needs exactly 10 scenes");
}

#[test]
fn synth_then_inspect_a_tiny_world() {
    let dir = common::scratch("cli-synth-tiny");
    let cfg = dir.join("s.yaml");
    std::fs::write(&cfg, "scenes: 2\nscene_seconds: 1.0\n").unwrap();
    let out = gp()
        .args([
            "synth",
            "--out",
            dir.join("w").to_str().unwrap(),
            "--version",
            "v1.0-tiny",
            "--config",
            cfg.to_str().unwrap(),
            "--set",
            "sweeps_per_keyframe=1",
            "--seed",
            "3",
            "--beams",
            "16",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v = json_of(&["inspect", dir.join("w").to_str().unwrap(), "--json"]);
    assert_eq!(v["kind"], "nuscenes");
    assert_eq!(v["scenes"], 2);
    let samples = v["samples"].as_u64().unwrap();
    assert!(samples >= 4, "{samples}");
    // One sweep after every keyframe (the scene timeline ends on a sweep).
    assert_eq!(v["sweeps"].as_u64().unwrap(), samples);
    assert!(v["points"].as_u64().unwrap() > 5_000 * samples, "16 beams still give thousands of points a sweep");
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("w/synth.json")).unwrap()).unwrap();
    assert_eq!(info["config"]["beams"], 16);
    assert_eq!(info["config"]["seed"], 3);
    // Boxes by lidar points, counted here from sample_annotation.json itself (not through the loader),
    // in the buckets 0, 1-4, 5-14, 15+ (15 = the panoptic devkit's min_inst_points).
    let anns: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(dir.join("w/v1.0-tiny/sample_annotation.json")).unwrap()).unwrap();
    let mut want = [0u64; 4];
    for a in &anns {
        want[match a["num_lidar_pts"].as_u64().unwrap() {
            0 => 0,
            1..=4 => 1,
            5..=14 => 2,
            _ => 3,
        }] += 1;
    }
    assert!(want[3] > 0 && want[1] + want[2] > 0, "the tiny world has small and large boxes: {want:?}");
    let segs = &v["thing_segments"];
    assert_eq!(segs["files_read"].as_u64().unwrap(), samples);
    for (k, w) in ["0", "1-4", "5-14", "15+"].iter().zip(want) {
        assert_eq!(v["box_lidar_points"][k], w, "boxes with {k} points");
        // The simulator's num_lidar_pts counts the returns it labels with the box's instance, so the
        // panoptic files' thing segments fall in the same buckets (none has 0 points).
        assert_eq!(segs["by_points"][k], if *k == "0" { 0 } else { w }, "thing segments with {k} points");
    }
}

#[test]
fn eval_nuscenes_on_perfect_and_degraded_results() {
    let root = common::small_world();
    let db = ghostpoint::data::nuscenes::db::NuScenesDb::load(&root, "v1.0-synth").unwrap();
    let gt = ghostpoint::tasks::eval::nuscenes_ground_truth(&db, "val").unwrap();
    // Results = the ground truth itself (score 0.9), then the same shifted by 1.5 m in x.
    let mk = |shift: f64| {
        let mut results = serde_json::Map::new();
        for token in gt.samples.keys() {
            let boxes: Vec<serde_json::Value> = gt
                .boxes
                .get(token)
                .map(|v| v.as_slice())
                .unwrap_or(&[])
                .iter()
                // Boxes without points are not in the evaluated GT: predicting them would be false positives.
                .filter(|b| b.num_pts > 0)
                .map(|b| {
                    let vel = if b.velocity[0].is_finite() { b.velocity } else { [0.0, 0.0] };
                    serde_json::json!({"sample_token": token, "translation": [b.translation[0] + shift, b.translation[1], b.translation[2]],
                        "size": b.size, "rotation": b.rotation, "velocity": vel, "detection_name": b.detection_name.name(),
                        "detection_score": 0.9, "attribute_name": b.attribute_name})
                })
                .collect();
            results.insert(token.clone(), serde_json::Value::Array(boxes));
        }
        serde_json::json!({"meta": {"use_camera": false, "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false}, "results": results})
    };
    let dir = common::scratch("cli-eval-nus");
    for (name, shift) in [("perfect", 0.0), ("shifted", 1.5)] {
        let res = dir.join(format!("{name}.json"));
        std::fs::write(&res, serde_json::to_vec(&mk(shift)).unwrap()).unwrap();
        let out = dir.join(format!("{name}_summary.json"));
        let o = gp()
            .args([
                "eval",
                "nuscenes",
                "--dataroot",
                root.to_str().unwrap(),
                "--version",
                "v1.0-synth",
                "--split",
                "val",
                "--results",
                res.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--by",
                "visibility",
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        let car = &m["label_aps"]["car"];
        // AP by visibility: the synthetic tree writes visibility tokens; perfect results are perfect in
        // every bucket that has cars.
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("metrics_by_visibility.json")).unwrap()).unwrap();
        let buckets: Vec<&str> = ["1", "2", "3", "4"].into_iter().filter(|t| v[*t]["n_gt"]["car"].as_u64().unwrap_or(0) > 0).collect();
        assert!(buckets.len() >= 2, "cars in at least two visibility levels: {v}");
        for t in &buckets {
            let ap = v[*t]["label_aps"]["car"]["0.5"].as_f64().unwrap();
            assert!(if shift == 0.0 { (ap - 1.0).abs() < 1e-9 } else { ap == 0.0 }, "bucket {t}: {ap}");
        }
        if shift == 0.0 {
            assert!(m["mean_ap"].as_f64().unwrap() > 0.5, "{}", m["mean_ap"]);
            assert!((car["0.5"].as_f64().unwrap() - 1.0).abs() < 1e-9);
            assert!(m["label_tp_errors"]["car"]["trans_err"].as_f64().unwrap() < 1e-9);
        } else {
            // 1.5 m off: no match at 0.5 and 1 m; at 2 m nearly all match (boxes shifted across the 50 m
            // range limit or onto a neighbour cost a little).
            assert_eq!(car["0.5"].as_f64().unwrap(), 0.0);
            assert_eq!(car["1.0"].as_f64().unwrap(), 0.0);
            assert!(car["2.0"].as_f64().unwrap() > 0.8, "{}", car["2.0"]);
            assert!((m["label_tp_errors"]["car"]["trans_err"].as_f64().unwrap() - 1.5).abs() < 0.05);
        }
        assert!(dir.join("metrics_details.json").exists());
    }
    // Unknown sample token in the results: a clear data error.
    let mut bad = mk(0.0);
    bad["results"].as_object_mut().unwrap().insert("nope".into(), serde_json::json!([]));
    let res = dir.join("bad.json");
    std::fs::write(&res, serde_json::to_vec(&bad).unwrap()).unwrap();
    let o = gp()
        .args([
            "eval",
            "nuscenes",
            "--dataroot",
            root.to_str().unwrap(),
            "--version",
            "v1.0-synth",
            "--split",
            "val",
            "--results",
            res.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn eval_waymo_on_the_real_ground_truth() {
    let Some(shared) = common::shared("eval_waymo_on_the_real_ground_truth") else { return };
    let gt = shared.join("data/real/waymo/mmdet3d_tests/waymo_format/gt.bin");
    let dir = common::scratch("cli-eval-waymo");
    let out = dir.join("m.json");
    let o = gp()
        .args(["eval", "waymo", "--gt", gt.to_str().unwrap(), "--pred", gt.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2: [mAP 1"), "{text}");
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    // Waymo accumulates AP in float32, as its C++ does: 1 up to rounding.
    assert!((m["breakdowns"]["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"]["mAP"].as_f64().unwrap() - 1.0).abs() < 1e-6);
}

/// `inspect … | head` with the reader gone: the program ends by SIGPIPE (status 141 in a shell), as
/// `cat` does, with nothing on stderr. Before, `println!` panicked with "failed printing to stdout".
#[test]
fn closed_stdout_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let dir = common::scratch("cli-closed-stdout");
    let pcd = dir.join("a.pcd.bin");
    let pts: Vec<[f32; 5]> = (0..100).map(|i| [i as f32, 1.0, 2.0, 3.0, 0.0]).collect();
    std::fs::write(&pcd, ghostpoint::data::pcd::encode(&pts)).unwrap();
    for json in [false, true] {
        let mut cmd = gp();
        cmd.args(["inspect", pcd.to_str().unwrap()]);
        if json {
            cmd.arg("--json");
        }
        let mut child =
            cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.signal(), Some(13), "SIGPIPE expected; status {:?}, stderr {stderr}", out.status);
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}

/// A panic on the main thread exits with 1 and an "internal error" line, never Rust's 101.
#[test]
fn main_thread_panic_exits_with_one() {
    let out = gp().args(["model", "--config", "tiny"]).env("GHOSTPOINT_TEST_PANIC", "1").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("error: internal error") && stderr.contains("GHOSTPOINT_TEST_PANIC"), "{stderr}");
}
