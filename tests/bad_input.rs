//! Every bad input the foundation issue lists gives one clear error naming the file and what is wrong
//! (or, for bad points and empty scans, a counted warning), never a panic.
mod common;
use ghostpoint::data::nuscenes::db::NuScenesDb;
use ghostpoint::data::nuscenes::source::{NuScenesSource, NuScenesView};
use ghostpoint::data::source::ScanSource;
use std::path::Path;
use std::sync::atomic::Ordering;

fn view(root: &Path, sweeps: usize) -> NuScenesView {
    NuScenesView { dataroot: root.to_path_buf(), version: "v1.0-test".into(), split: "train".into(), sweeps, point_labels: true }
}

fn err_of<T>(r: ghostpoint::Result<T>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => {
            assert_eq!(e.exit_code(), 1, "data errors exit with 1: {e}");
            e.to_string()
        }
    }
}

#[test]
fn valid_tiny_tree_loads_with_sweeps_boxes_and_velocity() {
    let root = common::tiny_tree(&common::scratch("tiny-ok"));
    let src = NuScenesSource::open(view(&root, 2)).unwrap();
    assert_eq!(src.len(), 2);
    let s1 = src.load(1).unwrap();
    // 4 keyframe points + 3 of the sweep's (one is inside the ±1 m square and removed).
    assert_eq!(s1.points.len(), 7);
    // The sweep was taken 0.25 s earlier from an ego 1 m behind: its points shift by −1 m in x.
    assert!((s1.points[4][0] - (9.1 - 1.0)).abs() < 1e-5);
    assert!((s1.points[4][4] - 0.25).abs() < 1e-6);
    assert!((s1.points[0][3] - 100.0 / 255.0).abs() < 1e-6);
    let b = &s1.boxes[0];
    // Global x = 11 with ego at x = 2 and the LiDAR 0.9 m ahead of the ego origin: 8.1 m ahead.
    assert!((b.bbox.center[0] - 8.1).abs() < 1e-9 && (b.bbox.center[2] - (0.8 - 1.8)).abs() < 1e-9);
    assert_eq!(b.bbox.size, [4.5, 1.9, 1.6]);
    // Velocity from prev only: 1 m in 0.5 s.
    assert!((b.bbox.velocity[0] - 2.0).abs() < 1e-9);
    assert_eq!(b.attribute, "vehicle.parked");
    assert_eq!(b.difficulty, 4);
}

#[test]
fn missing_table_is_named() {
    let root = common::tiny_tree(&common::scratch("tiny-missing-table"));
    std::fs::remove_file(root.join("v1.0-test/ego_pose.json")).unwrap();
    let e = err_of(NuScenesDb::load(&root, "v1.0-test"));
    assert!(e.contains("ego_pose.json") && e.contains("missing table 'ego_pose'"), "{e}");
}

#[test]
fn broken_token_link_names_table_row_and_key() {
    let root = common::tiny_tree(&common::scratch("tiny-broken-link"));
    let p = root.join("v1.0-test/sample_data.json");
    let t = std::fs::read_to_string(&p).unwrap().replacen("\"ego1\"", "\"ego-nope\"", 1);
    std::fs::write(&p, t).unwrap();
    let e = err_of(NuScenesDb::load(&root, "v1.0-test"));
    assert!(e.contains("sample_data.json") && e.contains("sd1") && e.contains("ego_pose_token") && e.contains("ego-nope"), "{e}");
}

#[test]
fn wrong_type_in_table_names_the_field() {
    let root = common::tiny_tree(&common::scratch("tiny-bad-type"));
    let p = root.join("v1.0-test/sample.json");
    let t = std::fs::read_to_string(&p).unwrap().replacen("1000000", "\"soon\"", 1);
    std::fs::write(&p, t).unwrap();
    let e = err_of(NuScenesDb::load(&root, "v1.0-test"));
    assert!(e.contains("sample.json") && e.contains("timestamp"), "{e}");
}

#[test]
fn missing_and_truncated_point_files() {
    let root = common::tiny_tree(&common::scratch("tiny-files"));
    std::fs::remove_file(root.join("sweeps/LIDAR_TOP/w1.pcd.bin")).unwrap();
    let src = NuScenesSource::open(view(&root, 2)).unwrap();
    let e = err_of(src.load(1));
    assert!(e.contains("w1.pcd.bin"), "{e}");
    let k0 = root.join("samples/LIDAR_TOP/k0.pcd.bin");
    let bytes = std::fs::read(&k0).unwrap();
    std::fs::write(&k0, &bytes[..bytes.len() - 7]).unwrap();
    let e = err_of(src.load(0));
    assert!(e.contains("k0.pcd.bin") && e.contains("truncated") && e.contains("multiple of 20"), "{e}");
}

#[test]
fn nan_points_and_empty_scans_are_counted_warnings() {
    let root = common::tiny_tree(&common::scratch("tiny-nan"));
    let mut pts = ghostpoint::data::pcd::read(&root.join("samples/LIDAR_TOP/k0.pcd.bin")).unwrap().0;
    pts[1][2] = f32::NAN;
    pts[2][0] = f32::INFINITY;
    std::fs::write(root.join("samples/LIDAR_TOP/k0.pcd.bin"), ghostpoint::data::pcd::encode(&pts)).unwrap();
    std::fs::write(root.join("samples/LIDAR_TOP/k1.pcd.bin"), b"").unwrap();
    let src = NuScenesSource::open(view(&root, 1)).unwrap();
    let s0 = src.load(0).unwrap();
    assert_eq!(s0.points.len(), 2);
    let s1 = src.load(1).unwrap();
    assert!(s1.points.is_empty());
    assert_eq!(src.warnings.non_finite_points.load(Ordering::Relaxed), 2);
    assert_eq!(src.warnings.empty_scans.load(Ordering::Relaxed), 1);
    assert!(src.warnings.summary().unwrap().contains("2 non-finite points"));
}

#[test]
fn unknown_split_and_version_are_clear() {
    let root = common::tiny_tree(&common::scratch("tiny-split"));
    let mut v = view(&root, 1);
    v.split = "nope".into();
    let e = NuScenesSource::open(v).err().unwrap();
    assert_eq!(e.exit_code(), 2);
    assert!(e.to_string().contains("unknown split 'nope'") && e.to_string().contains("train"), "{e}");
    let e = err_of(NuScenesDb::load(&root, "v9"));
    assert!(e.contains("v9"), "{e}");
}
