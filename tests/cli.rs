//! The binary end to end: `inspect` on every kind it knows, exit codes for usage, config and data
//! errors, and `synth` through its YAML config, `--set` and flags.
mod common;
use std::process::Command;

fn gp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ghostpoint"))
}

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
}
