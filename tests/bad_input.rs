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

fn err_of<T, E: Into<ghostpoint::Error>>(r: Result<T, E>) -> String {
    match r.map_err(Into::into) {
        Ok(_) => panic!("expected an error"),
        Err(e) => {
            assert_eq!(e.exit_code(), 1, "data errors exit with 1: {e}");
            e.to_string()
        }
    }
}

#[test]
fn valid_tiny_tree_loads_with_sweeps_boxes_and_velocity() {
    let dir = common::scratch("tiny-ok");
    let root = common::tiny_tree(&dir);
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
    let dir = common::scratch("tiny-missing-table");
    let root = common::tiny_tree(&dir);
    std::fs::remove_file(root.join("v1.0-test/ego_pose.json")).unwrap();
    let e = err_of(NuScenesDb::load(&root, "v1.0-test"));
    assert!(e.contains("ego_pose.json") && e.contains("missing table 'ego_pose'"), "{e}");
}

#[test]
fn broken_token_link_names_table_row_and_key() {
    let dir = common::scratch("tiny-broken-link");
    let root = common::tiny_tree(&dir);
    let p = root.join("v1.0-test/sample_data.json");
    let t = std::fs::read_to_string(&p).unwrap().replacen("\"ego1\"", "\"ego-nope\"", 1);
    std::fs::write(&p, t).unwrap();
    let e = err_of(NuScenesDb::load(&root, "v1.0-test"));
    assert!(e.contains("sample_data.json") && e.contains("sd1") && e.contains("ego_pose_token") && e.contains("ego-nope"), "{e}");
}

#[test]
fn wrong_type_in_table_names_the_field() {
    let dir = common::scratch("tiny-bad-type");
    let root = common::tiny_tree(&dir);
    let p = root.join("v1.0-test/sample.json");
    let t = std::fs::read_to_string(&p).unwrap().replacen("1000000", "\"soon\"", 1);
    std::fs::write(&p, t).unwrap();
    let e = err_of(NuScenesDb::load(&root, "v1.0-test"));
    assert!(e.contains("sample.json") && e.contains("timestamp"), "{e}");
}

#[test]
fn missing_and_truncated_point_files() {
    let dir = common::scratch("tiny-files");
    let root = common::tiny_tree(&dir);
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
    let dir = common::scratch("tiny-nan");
    let root = common::tiny_tree(&dir);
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
    let dir = common::scratch("tiny-split");
    let root = common::tiny_tree(&dir);
    let mut v = view(&root, 1);
    v.split = "nope".into();
    let e = NuScenesSource::open(v).err().unwrap();
    assert_eq!(e.exit_code(), 2);
    assert!(e.to_string().contains("unknown split 'nope'") && e.to_string().contains("train"), "{e}");
    let e = err_of(NuScenesDb::load(&root, "v9"));
    assert!(e.contains("v9"), "{e}");
}

/// Set `table[row][key] = value` in a tiny tree's JSON table.
fn poke(root: &Path, table: &str, row: usize, key: &str, value: serde_json::Value) {
    let p = root.join(format!("v1.0-test/{table}.json"));
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    v[row][key] = value;
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
}

/// Zero quaternions and degenerate / huge box sizes: an error naming the table, row, token and key.
/// Before, a zero quaternion became a NaN pose silently and sizes were never checked.
#[test]
fn hostile_geometry_names_table_row_and_key() {
    let cases: [(&str, usize, &str, serde_json::Value, &str); 6] = [
        ("ego_pose", 1, "rotation", serde_json::json!([0.0, 0.0, 0.0, 0.0]), "ego1"),
        ("calibrated_sensor", 0, "rotation", serde_json::json!([0.0, 0.0, 0.0, 0.0]), "row 0"),
        ("sample_annotation", 0, "rotation", serde_json::json!([0.0, 0.0, 0.0, 0.0]), "row 0"),
        ("sample_annotation", 0, "size", serde_json::json!([0.0, 4.5, 1.6]), "size"),
        ("sample_annotation", 0, "size", serde_json::json!([1.9, -4.5, 1.6]), "size"),
        ("sample_annotation", 0, "size", serde_json::json!([1.9, 4.5, 1e9]), "at most 100"),
    ];
    for (i, (table, row, key, value, also)) in cases.into_iter().enumerate() {
        let dir = common::scratch(&format!("tiny-hostile-{i}"));
        let root = common::tiny_tree(&dir);
        poke(&root, table, row, key, value);
        let e = err_of(NuScenesDb::load(&root, "v1.0-test"));
        assert!(e.contains(&format!("{table}.json")) && e.contains(&format!("row {row}")) && e.contains(key) && e.contains(also), "{e}");
    }
}

#[test]
fn waymo_poses_objects_files_and_eval_sizes_are_validated() {
    use ghostpoint::data::waymo::frame::check_rigid;
    let id = [[1.0, 0.0, 0.0, 5.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    assert!(check_rigid(&id).is_ok());
    let mut zero = [[0.0; 4]; 4];
    zero[3][3] = 1.0;
    assert!(check_rigid(&zero).unwrap_err().contains("orthonormal"));
    let mut scaled = id;
    scaled[0][0] = 2.0;
    assert!(check_rigid(&scaled).unwrap_err().contains("orthonormal"));
    let mut mirrored = id;
    mirrored[2][2] = -1.0;
    assert!(check_rigid(&mirrored).unwrap_err().contains("determinant"));
    let mut nan = id;
    nan[1][3] = f64::NAN;
    assert!(check_rigid(&nan).unwrap_err().contains("non-finite"));
    let mut far = id;
    far[0][3] = 1e9;
    assert!(check_rigid(&far).unwrap_err().contains("1e7"));

    let dir = common::scratch("waymo-objects-bad");
    let empty = dir.join("empty.bin");
    std::fs::write(&empty, b"").unwrap();
    let e = err_of(ghostpoint::data::waymo::objects::read_objects(&empty));
    assert!(e.contains("empty.bin") && e.contains("not a Waymo Objects file"), "{e}");
    let text = dir.join("notes.bin");
    std::fs::write(&text, b"\x28\x01").unwrap(); // valid protobuf: unknown field 5 = 1, so no objects
    let e = err_of(ghostpoint::data::waymo::objects::read_objects(&text));
    assert!(e.contains("notes.bin") && e.contains("not a Waymo Objects file"), "{e}");

    // An eval box of length 0 or negative height: named by object index and field.
    for (size, field) in [([0.0, 2.0, 1.5], "length"), ([4.0, 2.0, -1.0], "height")] {
        let ann = ghostpoint::data::scan::Annotation {
            bbox: ghostpoint::geom::boxes::Box3d::new([1.0, 2.0, 0.0], size, 0.0),
            label: Some(ghostpoint::data::scan::BoxLabel::Waymo(ghostpoint::data::classes::WaymoType::Vehicle)),
            category: "TYPE_VEHICLE".into(),
            instance: "a".into(),
            num_lidar_pts: 10,
            attribute: String::new(),
            difficulty: 1,
        };
        let objs = ghostpoint::data::waymo::proto::Objects {
            objects: vec![ghostpoint::data::waymo::objects::object_from_annotation("ctx", 7, &ann, 0.5)],
            ..Default::default()
        };
        let p = dir.join(format!("pred-{field}.bin"));
        ghostpoint::data::waymo::objects::write_objects(&p, &objs).unwrap();
        let e = err_of(ghostpoint::tasks::eval::waymo_boxes(&p, true));
        assert!(e.contains(&format!("pred-{field}.bin")) && e.contains("object 0") && e.contains(&format!("box.{field}")), "{e}");
    }
}
