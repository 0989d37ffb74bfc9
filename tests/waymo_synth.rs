//! The synthetic world as Waymo v1 segments (`write_waymo_tree`): read back with our own TFRecord
//! reader (CRCs verified), `WaymoFrame::decode` / `WaymoDataset` (range images through Waymo's
//! conversion incl. the extrinsic and pixel poses) and compared with an independent re-simulation of
//! the same scenes: every return decodes into its own pixel at the simulated point, labels carry the
//! simulated boxes, types, ids and hit counts, the `Objects` files hold exactly the labels, the Waymo
//! metric scores gt against itself at AP 1, and the same seed gives byte-identical files.
mod common;
use ghostpoint::data::classes::WaymoType;
use ghostpoint::data::source::ScanSource;
use ghostpoint::data::synth::lidar::SensorModel;
use ghostpoint::data::synth::{simulate_scene_with_sensor, Occlusion, SynthConfig, SynthScene};
use ghostpoint::data::waymo::objects::read_objects;
use ghostpoint_synth::waymo_tree::{label_id, waymo_type, LABEL_RANGE_M, SHARED_CALIBRATION_FRAME};
use ghostpoint::data::waymo::tfrecord::RecordReader;
use ghostpoint::data::waymo::{inspect_json, WaymoDataset, WaymoFrame, WaymoOptions};
use ghostpoint_synth::{write_waymo_tree, WaymoTreeSpec};
use ghostpoint::eval::waymo::{evaluate, WaymoConfig};
use ghostpoint::geom::transform::wrap_angle;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn sim(seed: u64, scenes: usize, seconds: f64) -> SynthConfig {
    SynthConfig {
        seed,
        scenes,
        scene_seconds: seconds,
        sweeps_per_keyframe: 2,
        beams: 32,
        beam_drop: 0.0,
        occlusion: Occlusion::Normal,
        world_version: 1,
    }
}

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn segments(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir).map(|r| r.flatten().map(|e| e.path()).collect()).unwrap_or_default();
    v.sort();
    v
}

/// Decode every frame of the segment of scene `k` and compare it with the re-simulated `scene`;
/// returns the number of labels checked.
fn check_segment(spec: &WaymoTreeSpec, k: usize, path: &Path, scene: &SynthScene) -> usize {
    let name = path.file_name().unwrap().to_str().unwrap();
    assert!(name.starts_with("segment-") && name.ends_with("_with_camera_labels.tfrecord"), "{name}");
    let records: Vec<_> = RecordReader::open(path).unwrap().collect::<ghostpoint_core::Result<_>>().unwrap();
    assert_eq!(records.len(), scene.frames.len());
    assert_eq!(records.len(), (spec.sim.scene_seconds * spec.frame_rate_hz as f64).round() as usize);
    let ext = spec.top.extrinsic;
    let (h, w) = (spec.top.inclinations.len(), spec.top.columns);
    let origin = scene.frames[0].ego_pose.translation;
    let mut labels_checked = 0;
    for (i, (rec, sf)) in records.iter().zip(&scene.frames).enumerate() {
        let f = WaymoFrame::decode(&rec.payload, path, rec.pos.offset, true).unwrap();
        let ctx = &name["segment-".len()..name.len() - "_with_camera_labels.tfrecord".len()];
        assert_eq!(f.context_name, ctx);
        assert_eq!(f.timestamp_micros, sf.timestamp_us);
        if i > 0 {
            assert_eq!(sf.timestamp_us - scene.frames[i - 1].timestamp_us, 1_000_000 / spec.frame_rate_hz as i64);
        }
        assert_eq!((f.time_of_day.as_str(), f.weather.as_str()), ("Day", "sunny"));
        assert!(f.location.starts_with("location_"));
        assert_eq!(f.lasers.len(), 1);
        assert_eq!((f.lasers[0].name, f.lasers[0].beam_inclinations.len()), (1, h));
        // Pose: the simulated ego pose, shifted so that the segment starts at the origin.
        for (r, row) in f.pose.iter().take(3).enumerate() {
            let t = sf.ego_pose.translation[r] - origin[r];
            assert!((row[3] - t).abs() < 1e-9, "frame {i} pose {:?}", f.pose);
        }
        if i == 0 {
            assert!(f.pose[0][3].abs() < 1e-12 && f.pose[1][3].abs() < 1e-12);
        }
        // Points: one per simulated return, in its own pixel, at the simulated point.
        assert_eq!(f.range_images, 2, "both returns are present");
        assert_eq!(f.points.len(), sf.points.len(), "frame {i}: no return is lost or duplicated");
        assert!(!f.points.is_empty());
        let mut by_pixel: BTreeMap<(u16, u16), &ghostpoint::data::synth::SimPoint> = BTreeMap::new();
        for p in &sf.points {
            let row = (h - 1 - p.ring as usize) as u16;
            assert!(by_pixel.insert((row, p.column), p).is_none(), "frame {i}: two simulated returns in one pixel");
        }
        let mut worst: f64 = 0.0;
        for q in &f.points {
            assert_eq!((q.laser, q.ret), (1, 0));
            assert!((q.col as usize) < w && (q.row as usize) < h);
            let p = by_pixel[&(q.row, q.col)];
            let v = ext.apply([p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64]);
            let d = (0..3).map(|j| (q.xyz[j] as f64 - v[j]).abs()).fold(0.0, f64::max);
            worst = worst.max(d);
            assert_eq!(q.range, p.range);
            assert_eq!(q.intensity, p.intensity / 255.0);
            assert_eq!(q.elongation, p.elongation);
            assert!(!q.in_nlz && q.range <= spec.top.max_range as f32 && q.range >= 1.0);
        }
        assert!(worst < 2e-3, "frame {i}: decoded points are up to {worst} m from the simulated ones");

        // Labels: the simulated objects of the labelled types within range, boxes in the vehicle frame.
        let to_vehicle = sf.ego_pose.inverse();
        let expected: Vec<_> = sf
            .objects
            .iter()
            .filter_map(|st| {
                let obj = &scene.objects[st.object as usize];
                let t = waymo_type(obj.category, st.attribute)?;
                let c = to_vehicle.apply(st.bbox.center);
                (c[0].hypot(c[1]) <= LABEL_RANGE_M && st.num_lidar_pts > 0).then_some((st, t, c))
            })
            .collect();
        assert_eq!(f.labels.len(), expected.len(), "frame {i}");
        let by_id: BTreeMap<&str, _> = f.labels.iter().map(|l| (l.id.as_str(), l)).collect();
        assert_eq!(by_id.len(), f.labels.len(), "ids are unique within a frame");
        let scan_pts: Vec<[f64; 3]> = f.points.iter().map(|p| [p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64]).collect();
        for (st, t, c) in expected {
            let l = by_id[label_id(spec.sim.seed, k, st.object).as_str()];
            assert_eq!(l.type_id, t as i32);
            assert!(l.bbox.center.iter().zip(&c).all(|(a, b)| (a - b).abs() < 1e-9), "{:?} vs {c:?}", l.bbox.center);
            assert!(l.bbox.size.iter().zip(&st.bbox.size).all(|(a, b)| (a - b).abs() < 1e-12));
            let yaw = sf.ego_pose.rotation.yaw();
            assert!(wrap_angle(l.bbox.yaw - (st.bbox.yaw - yaw)).abs() < 1e-9);
            let v = to_vehicle.apply_vec([st.bbox.velocity[0], st.bbox.velocity[1], 0.0]);
            assert!((l.speed[0] - v[0]).abs() < 1e-9 && (l.speed[1] - v[1]).abs() < 1e-9);
            assert!(l.accel[0].is_finite() && l.accel[1].is_finite());
            assert_eq!(l.num_lidar_points, st.num_lidar_pts as i64);
            assert_eq!(l.num_top_lidar_points, st.num_lidar_pts as i64);
            assert_eq!(l.detection_difficulty, if st.num_lidar_pts <= 5 { 2 } else { 0 });
            // The object's own returns lie in its box (decoded cloud), so the box holds at least as many
            // decoded points as the label counts.
            let inside = scan_pts.iter().filter(|p| l.bbox.contains_margin(**p, 0.06)).count();
            assert!(inside >= st.num_lidar_pts as usize, "label {}: {inside} points in the box, {} hits", l.id, st.num_lidar_pts);
            labels_checked += 1;
        }
    }
    labels_checked
}

#[test]
fn segments_decode_to_the_simulated_world() {
    let base = common::scratch("waymo-synth");
    let spec = WaymoTreeSpec::new(base.join("tree"), sim(21, 2, 1.0));
    let t = std::time::Instant::now();
    let summary = write_waymo_tree(&spec, &indicatif::ProgressBar::hidden()).unwrap();
    let wall = t.elapsed().as_secs_f64();
    eprintln!(
        "waymo synth: {} frames, {} points, {} labels, {:.1} MB in {wall:.1} s wall; per frame {:.0} ms simulating, {:.0} ms building/compressing/writing",
        summary.frames,
        summary.points,
        summary.labels,
        summary.bytes as f64 / 1e6,
        1e3 * summary.simulate_seconds / summary.frames as f64,
        1e3 * summary.write_seconds / summary.frames as f64
    );
    assert_eq!((summary.segments, summary.training_segments, summary.validation_segments, summary.frames), (2, 1, 1, 20));
    let root = &spec.out;
    let train = segments(&root.join("training"));
    let val = segments(&root.join("validation"));
    assert_eq!((train.len(), val.len()), (1, 1));

    let model = SensorModel::Top(spec.top.clone());
    let mut labels = 0;
    let mut points = 0;
    let mut val_labels = 0;
    let mut types: BTreeMap<i32, usize> = BTreeMap::new();
    for (k, path) in [(0, &train[0]), (1, &val[0])] {
        let scene = simulate_scene_with_sensor(&spec.world(), k, &model).unwrap();
        let n = check_segment(&spec, k, path, &scene);
        if k == 1 {
            val_labels = n;
        }
        labels += n;
        points += scene.frames.iter().map(|f| f.points.len()).sum::<usize>();
        // inspect: a TFRecord of frames with points.
        let j = inspect_json(path).unwrap();
        assert_eq!(j["kind"], "waymo_tfrecord");
        assert_eq!(j["frames"], 10);
        assert_eq!(j["points"].as_u64().unwrap() as usize, scene.frames.iter().map(|f| f.points.len()).sum::<usize>());
        assert!(j["points"].as_u64().unwrap() > 0);
        assert_eq!(j["lasers"][0]["beam_inclinations"], 64);
        for (t, c) in j["labels_by_type"].as_object().unwrap() {
            let id = [WaymoType::Vehicle, WaymoType::Pedestrian, WaymoType::Cyclist]
                .into_iter()
                .find(|w| w.proto_name() == t)
                .unwrap_or_else(|| panic!("unexpected type {t}"));
            *types.entry(id as i32).or_insert(0) += c.as_u64().unwrap() as usize;
        }
    }
    assert_eq!((summary.labels, summary.points), (labels, points));
    assert!(types.get(&1).copied().unwrap_or(0) > 0, "the world has labelled vehicles: {types:?}");
    assert!(labels > 20, "{labels}");

    // The dataset view: 10 Hz frames as scans, with points and labelled boxes.
    let ds = WaymoDataset::open(root.join("training"), WaymoOptions { sweeps: 2, ..Default::default() }).unwrap();
    assert_eq!(ds.len(), 10);
    let s = ds.load(3).unwrap();
    assert!(s.points.len() > 50_000, "{}", s.points.len());
    assert!(s.points.iter().any(|p| (p[4] - 0.1).abs() < 1e-6), "the previous frame, 0.1 s earlier, is merged");
    assert!(s.boxes.iter().any(|b| b.label.is_some()));

    // Objects files: every label once, with its frame.
    let gt = read_objects(root.join("gt.bin")).unwrap();
    assert_eq!(gt.objects.len(), labels);
    assert!(gt.objects.iter().all(|o| o.context_name.is_some() && o.frame_timestamp_micros.is_some() && o.object.is_some()));
    let vgt = read_objects(root.join("validation_gt.bin")).unwrap();
    assert_eq!(vgt.objects.len(), val_labels);
    let j = inspect_json(root.join("gt.bin")).unwrap();
    assert_eq!((j["kind"].as_str(), j["frames"].as_u64()), (Some("waymo_objects"), Some(20)));

    // The Waymo metric: gt against itself is perfect for vehicles at both levels.
    let g = ghostpoint::tasks::eval::waymo_boxes(&root.join("gt.bin"), false).unwrap();
    let p = ghostpoint::tasks::eval::waymo_boxes(&root.join("gt.bin"), true).unwrap();
    assert_eq!(g.len(), labels);
    let m = evaluate(&g, &p, &WaymoConfig::default()).unwrap();
    for level in ["LEVEL_1", "LEVEL_2"] {
        let b = m.get(&format!("OBJECT_TYPE_TYPE_VEHICLE_{level}")).unwrap();
        assert!((b.map - 1.0).abs() < 1e-6, "{level}: {}", b.map);
    }
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn same_seed_gives_byte_identical_segments() {
    let base = common::scratch("waymo-synth-determinism");
    let bar = indicatif::ProgressBar::hidden();
    let spec = |dir: &str, seed: u64| WaymoTreeSpec::new(base.join(dir), sim(seed, 1, 0.5));
    write_waymo_tree(&spec("a", 4), &bar).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    pool.install(|| write_waymo_tree(&spec("b", 4), &bar).unwrap());
    let (a, b) = (files(&base.join("a")), files(&base.join("b")));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert_eq!(a.len(), 3, "{:?}", a.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(v == &b[k], "{k} differs");
    }
    write_waymo_tree(&spec("c", 5), &bar).unwrap();
    let c = files(&base.join("c"));
    assert!(a.iter().any(|(k, v)| c.get(k).map(|w| w != v).unwrap_or(true)), "a different seed changes the output");
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn unwritable_output_and_bad_specs_are_errors() {
    let base = common::scratch("waymo-synth-bad");
    let blocker = base.join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let e = write_waymo_tree(&WaymoTreeSpec::new(&blocker, sim(1, 1, 0.5)), &indicatif::ProgressBar::hidden()).unwrap_err();
    assert!(e.to_string().contains(&blocker.display().to_string()), "{e}");
    let bad = WaymoTreeSpec { frame_rate_hz: 0, ..WaymoTreeSpec::new(base.join("x"), sim(1, 1, 0.5)) };
    assert!(write_waymo_tree(&bad, &indicatif::ProgressBar::hidden()).unwrap_err().to_string().contains("frame_rate_hz"));
    assert!(!base.join("x").exists(), "nothing is written for an invalid spec");
    // A folder holding another world's segment is refused before anything is written; the same spec
    // may overwrite its own files.
    let spec = WaymoTreeSpec::new(base.join("y"), sim(1, 1, 0.5));
    write_waymo_tree(&spec, &indicatif::ProgressBar::hidden()).unwrap();
    write_waymo_tree(&spec, &indicatif::ProgressBar::hidden()).unwrap();
    let other = WaymoTreeSpec::new(base.join("y"), sim(2, 1, 0.5));
    let e = write_waymo_tree(&other, &indicatif::ProgressBar::hidden()).unwrap_err().to_string();
    assert!(e.contains("segment-") && e.contains("already in the output folder"), "{e}");
    assert_eq!(segments(&base.join("y/training")).len(), 1);
    std::fs::remove_dir_all(&base).unwrap();
}

/// With the real TOP calibration (GHOSTPOINT_SHARED): its explicit, non-uniform inclinations and its
/// rotated extrinsic still put every return into its own pixel at the simulated point.
#[test]
fn real_top_calibration_round_trips() {
    let Some(shared) = ghostpoint::testing::shared_dir("real_top_calibration") else { return };
    let base = common::scratch("waymo-synth-real-calib");
    let spec = WaymoTreeSpec::new(base.join("tree"), sim(9, 1, 0.5))
        .with_calibration_from(&PathBuf::from(shared).join(SHARED_CALIBRATION_FRAME))
        .unwrap();
    assert_ne!(spec.top.inclinations, ghostpoint::data::synth::lidar::TopLaser::builtin_inclinations());
    write_waymo_tree(&spec, &indicatif::ProgressBar::hidden()).unwrap();
    let seg = segments(&spec.out.join("training"));
    let scene = simulate_scene_with_sensor(&spec.world(), 0, &SensorModel::Top(spec.top.clone())).unwrap();
    check_segment(&spec, 0, &seg[0], &scene);
    std::fs::remove_dir_all(&base).unwrap();
}
