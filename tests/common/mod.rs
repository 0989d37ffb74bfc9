//! Shared helpers for integration tests.
#![allow(dead_code)]
use std::path::PathBuf;
use std::process::{Command, Output};

/// The `ghostpoint` binary under test.
pub fn gp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ghostpoint"))
}

/// Run the binary with `args`; its output whatever the exit status.
pub fn gp_output<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    gp().args(args).output().expect("the ghostpoint binary runs")
}

/// Run the binary with `args` and require success (its stdout and stderr in the failure message).
pub fn gp_ok<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    let out = gp_output(args);
    let shown: Vec<String> = args.iter().map(|a| a.as_ref().to_string_lossy().into_owned()).collect();
    assert!(out.status.success(), "{shown:?}\n{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    out
}

/// The shared data folder (`ghostpoint::testing::shared_dir`: GHOSTPOINT_SHARED, else ../shared),
/// or None with a visible skip message; under CI=true a missing folder fails.
pub fn shared(test: &str) -> Option<PathBuf> {
    ghostpoint::testing::shared_dir(test)
}

/// `pretrain --config tiny-ghostpoint.yaml` on the nuScenes tree at `root` (version v1.0-synth, split
/// train) with these further `--set` overrides; the caller adds `--run-dir` / `--resume` and the rest.
pub fn tiny_pretrain_args(root: &std::path::Path, sets: &[String]) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "pretrain".into(),
        "--config".into(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint.yaml").into(),
    ];
    let base = [format!("data.dataroot={}", root.display()), "data.version=v1.0-synth".into(), "data.split=train".into()];
    for s in base.iter().chain(sets) {
        a.push("--set".into());
        a.push(s.clone());
    }
    a
}

/// The `--set` values that point a transfer config's `train` and `val` at the small world at `root`
/// (version v1.0-synth, splits train / val).
pub fn small_world_sets(root: &std::path::Path) -> Vec<String> {
    vec![
        format!("train.dataroot={}", root.display()),
        "train.version=v1.0-synth".into(),
        "train.split=train".into(),
        format!("val.dataroot={}", root.display()),
        "val.version=v1.0-synth".into(),
        "val.split=val".into(),
    ]
}

/// A fresh scratch directory under the target dir, removed when the guard drops, unless the test is
/// failing (a panicking thread keeps it, to look at) or `GHOSTPOINT_KEEP_SCRATCH` is set. Bind the
/// guard for the whole test (`let dir = scratch(..)`): a temporary (`scratch(..).join(..)`) would
/// remove the directory at once and leave what the test then writes there behind.
pub fn scratch(name: &str) -> Scratch {
    let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).expect("create scratch dir");
    Scratch(base)
}

/// See [`scratch`].
pub struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() && std::env::var_os("GHOSTPOINT_KEEP_SCRATCH").is_none() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

use ghostpoint::data::nuscenes::schema::*;

/// Write a minimal, valid nuScenes tree by hand: one scene, two keyframes (each 4 points) and one
/// sweep, one annotated car present in both keyframes. Returns the dataroot.
pub fn tiny_tree(dir: &std::path::Path) -> PathBuf {
    let v = dir.join("v1.0-test");
    std::fs::create_dir_all(&v).unwrap();
    std::fs::create_dir_all(dir.join("samples/LIDAR_TOP")).unwrap();
    std::fs::create_dir_all(dir.join("sweeps/LIDAR_TOP")).unwrap();
    let w = |name: &str, value: serde_json::Value| {
        std::fs::write(v.join(format!("{name}.json")), serde_json::to_vec_pretty(&value).unwrap()).unwrap()
    };
    let cat = Category { token: "cat-car".into(), name: "vehicle.car".into(), description: "car".into(), index: Some(17) };
    w("category", serde_json::json!([cat]));
    w(
        "attribute",
        serde_json::json!([Attribute { token: "attr-parked".into(), name: "vehicle.parked".into(), description: "".into() }]),
    );
    w("visibility", serde_json::json!([Visibility { token: "4".into(), level: "v80-100".into(), description: "".into() }]));
    w(
        "sensor",
        serde_json::json!([Sensor { token: "sensor-lidar".into(), channel: "LIDAR_TOP".into(), modality: "lidar".into() }]),
    );
    w(
        "calibrated_sensor",
        serde_json::json!([CalibratedSensor {
            token: "calib".into(),
            sensor_token: "sensor-lidar".into(),
            translation: [0.9, 0.0, 1.8],
            rotation: [1.0, 0.0, 0.0, 0.0],
            camera_intrinsic: vec![]
        }]),
    );
    let ego = |t: &str, ts: i64, x: f64| EgoPose {
        token: t.into(),
        timestamp: ts,
        rotation: [1.0, 0.0, 0.0, 0.0],
        translation: [x, 0.0, 0.0],
    };
    w("ego_pose", serde_json::json!([ego("ego0", 1_000_000, 0.0), ego("ego1", 1_250_000, 1.0), ego("ego2", 1_500_000, 2.0)]));
    w(
        "log",
        serde_json::json!([Log {
            token: "log".into(),
            logfile: "l".into(),
            vehicle: "v".into(),
            date_captured: "2018-01-01".into(),
            location: "x".into()
        }]),
    );
    w(
        "map",
        serde_json::json!([Map {
            token: "map".into(),
            log_tokens: vec!["log".into()],
            category: "semantic_prior".into(),
            filename: "maps/map.png".into()
        }]),
    );
    w(
        "scene",
        serde_json::json!([Scene {
            token: "scene".into(),
            log_token: "log".into(),
            nbr_samples: 2,
            first_sample_token: "s0".into(),
            last_sample_token: "s1".into(),
            name: "scene-0001".into(),
            description: "".into()
        }]),
    );
    w(
        "sample",
        serde_json::json!([
            Sample { token: "s0".into(), timestamp: 1_000_000, prev: "".into(), next: "s1".into(), scene_token: "scene".into() },
            Sample { token: "s1".into(), timestamp: 1_500_000, prev: "s0".into(), next: "".into(), scene_token: "scene".into() }
        ]),
    );
    let sd = |t: &str, s: &str, e: &str, ts: i64, key: bool, f: &str, prev: &str, next: &str| SampleData {
        token: t.into(),
        sample_token: s.into(),
        ego_pose_token: e.into(),
        calibrated_sensor_token: "calib".into(),
        timestamp: ts,
        fileformat: "pcd".into(),
        is_key_frame: key,
        height: 0,
        width: 0,
        filename: f.into(),
        prev: prev.into(),
        next: next.into(),
    };
    w(
        "sample_data",
        serde_json::json!([
            sd("sd0", "s0", "ego0", 1_000_000, true, "samples/LIDAR_TOP/k0.pcd.bin", "", "sd1"),
            sd("sd1", "s1", "ego1", 1_250_000, false, "sweeps/LIDAR_TOP/w1.pcd.bin", "sd0", "sd2"),
            sd("sd2", "s1", "ego2", 1_500_000, true, "samples/LIDAR_TOP/k1.pcd.bin", "sd1", "")
        ]),
    );
    let ann = |t: &str, s: &str, x: f64, prev: &str, next: &str| SampleAnnotation {
        token: t.into(),
        sample_token: s.into(),
        instance_token: "inst".into(),
        visibility_token: "4".into(),
        attribute_tokens: vec!["attr-parked".into()],
        translation: [x, 0.0, 0.8],
        size: [1.9, 4.5, 1.6],
        rotation: [1.0, 0.0, 0.0, 0.0],
        prev: prev.into(),
        next: next.into(),
        num_lidar_pts: 2,
        num_radar_pts: 0,
    };
    w("sample_annotation", serde_json::json!([ann("a0", "s0", 10.0, "", "a1"), ann("a1", "s1", 11.0, "a0", "")]));
    w(
        "instance",
        serde_json::json!([Instance {
            token: "inst".into(),
            category_token: "cat-car".into(),
            nbr_annotations: 2,
            first_annotation_token: "a0".into(),
            last_annotation_token: "a1".into()
        }]),
    );
    let pts: Vec<[f32; 5]> =
        vec![[9.1, 0.0, -1.0, 100.0, 3.0], [9.2, 0.5, -0.5, 50.0, 4.0], [30.0, 5.0, -1.8, 10.0, 1.0], [0.5, 0.2, -1.8, 1.0, 0.0]];
    std::fs::write(dir.join("samples/LIDAR_TOP/k0.pcd.bin"), ghostpoint::data::pcd::encode(&pts)).unwrap();
    std::fs::write(dir.join("samples/LIDAR_TOP/k1.pcd.bin"), ghostpoint::data::pcd::encode(&pts)).unwrap();
    std::fs::write(dir.join("sweeps/LIDAR_TOP/w1.pcd.bin"), ghostpoint::data::pcd::encode(&pts)).unwrap();
    std::fs::write(v.join("splits.json"), br#"{"train": ["scene-0001"], "val": []}"#).unwrap();
    dir.to_path_buf()
}

/// The small synthetic world every test shares: generated once per test run (the first test binary
/// that needs it builds it in a temporary directory and renames it into place; the others wait for
/// it), keyed by the generator settings so a change regenerates it.
pub fn small_world() -> PathBuf {
    use ghostpoint_synth::nuscenes_tree::{write_tree, TreeSpec};
    use ghostpoint::data::synth::{Occlusion, SynthConfig};
    let sim = SynthConfig {
        seed: 7,
        scenes: 3,
        scene_seconds: 2.0,
        sweeps_per_keyframe: 2,
        beams: 32,
        beam_drop: 0.0,
        occlusion: Occlusion::Normal,
        world_version: ghostpoint::data::synth::WORLD_VERSION,
    };
    // scripts/test sets GHOSTPOINT_TEST_RUN per run, so a changed simulator is never served from an old
    // cache; plain `cargo test` reuses the last world of the same settings.
    let run = std::env::var("GHOSTPOINT_TEST_RUN").unwrap_or_else(|_| "manual".into());
    let run_hash = run.bytes().fold(0u64, |h, b| h.wrapping_mul(131).wrapping_add(b as u64));
    let key = format!("{:016x}", ghostpoint::util::rng::derive_seed(7, &[3, 2, 2, 32, sim.world_version as u64, run_hash]));
    let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("small-world-{key}"));
    if base.join("ready").exists() {
        return base;
    }
    let lock = base.with_extension("lock");
    // Only one process generates; the others poll for the marker.
    match std::fs::create_dir(&lock) {
        Ok(()) => {
            let tmp = base.with_extension(format!("tmp{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&tmp);
            let spec = TreeSpec { out: tmp.clone(), version: "v1.0-synth".into(), sim };
            write_tree(&spec, &indicatif::ProgressBar::hidden()).expect("generate the small synthetic world");
            std::fs::write(tmp.join("ready"), b"ok").unwrap();
            let _ = std::fs::remove_dir_all(&base);
            std::fs::rename(&tmp, &base).unwrap();
            let _ = std::fs::remove_dir(&lock);
        }
        Err(_) => {
            for _ in 0..1200 {
                if base.join("ready").exists() {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(250));
            }
            assert!(base.join("ready").exists(), "timed out waiting for the shared small world");
        }
    }
    base
}

/// Copy a checkpoint step directory (every file, manifest included).
pub fn copy_checkpoint(src: &std::path::Path, dst: &std::path::Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
    }
}

/// A file of the checkpoint `pointer` (`LATEST`, `BEST`) of a run directory names.
pub fn checkpoint_file(run: &std::path::Path, pointer: &str, file: &str) -> PathBuf {
    let name = std::fs::read_to_string(run.join("ckpt").join(pointer)).unwrap_or_else(|e| panic!("{}: {e}", run.display()));
    run.join("ckpt").join(name.trim()).join(file)
}

/// Copy the tree `src` to `dst` (a scratch copy of a world to corrupt).
pub fn copy_tree(src: &std::path::Path, dst: &std::path::Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let to = dst.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), &to).unwrap();
        }
    }
}
