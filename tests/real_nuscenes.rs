//! Checks against the real nuScenes sample in ../shared (see its PROVENANCE.md): the demo keyframe has
//! 34,688 points, 1,084 per ring, and counting points in the 69 oracle boxes (LiDAR frame,
//! [x, y, z_center, l, w, h, yaw]) reproduces the dataset's own num_lidar_pts for 61 of 69 boxes with a
//! summed absolute error of 29.
mod common;
use ghostpoint::data::pcd;
use ghostpoint::geom::boxes::Box3d;

#[test]
fn demo_sweep_points_and_oracle_box_counts() {
    let Some(shared) = common::shared("demo_sweep_points_and_oracle_box_counts") else { return };
    let dir = shared.join("data/real/nuscenes/mmdet3d_demo");
    let (pts, stats) = pcd::read(&dir.join("n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin")).unwrap();
    assert_eq!(stats.points, 34_688);
    assert_eq!(pts.len(), 34_688);
    let mut per_ring = [0usize; 32];
    for p in &pts {
        per_ring[p[4] as usize] += 1;
    }
    assert!(per_ring.iter().all(|&c| c == 1084), "{per_ring:?}");

    // The converted pickle writes Python's bare NaN (velocities); JSON has none, so read them as null.
    let text = std::fs::read_to_string(dir.join("n015-2018-07-24-11-22-45+0800.pkl.json")).unwrap().replace("NaN", "null");
    let info: serde_json::Value = serde_json::from_str(&text).unwrap();
    let instances = info["data_list"][0]["instances"].as_array().unwrap();
    assert_eq!(instances.len(), 69);
    let (mut matches, mut abs_err) = (0, 0i64);
    for inst in instances {
        let b: Vec<f64> = inst["bbox_3d"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let bx = Box3d::new([b[0], b[1], b[2]], [b[3], b[4], b[5]], b[6]);
        let n = bx.count_points(pts.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])) as i64;
        let want = inst["num_lidar_pts"].as_i64().unwrap();
        matches += (n == want) as usize;
        abs_err += (n - want).abs();
    }
    assert_eq!((matches, abs_err), (61, 29));
}

#[test]
fn mmdet3d_test_sweeps_parse() {
    let Some(shared) = common::shared("mmdet3d_test_sweeps_parse") else { return };
    let dir = shared.join("data/real/nuscenes/mmdet3d_tests");
    let (a, _) =
        pcd::read(&dir.join("samples/LIDAR_TOP/n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin")).unwrap();
    let (b, _) =
        pcd::read(&dir.join("sweeps/LIDAR_TOP/n008-2018-09-18-12-07-26-0400__LIDAR_TOP__1537287083900561.pcd.bin")).unwrap();
    assert_eq!(a.len(), 100);
    assert_eq!(b.len(), 400);
    assert_eq!(&b[..100], &a[..]);
}
