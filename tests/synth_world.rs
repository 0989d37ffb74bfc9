//! The synthetic world as a nuScenes tree: byte-identical for a seed, loadable by our loader with
//! labels that agree with the geometry (instance points inside their boxes, num_lidar_pts equal to
//! the ray hits, motion-compensated sweeps that line up), and truth surfaces covering hidden parts.
mod common;
use ghostpoint::data::nuscenes::db::NuScenesDb;
use ghostpoint::data::nuscenes::source::{NuScenesSource, NuScenesView};
use ghostpoint_synth::nuscenes_tree::{write_tree, TreeSpec};
use ghostpoint::data::source::ScanSource;
use ghostpoint::data::synth::{Occlusion, SynthConfig};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::collections::BTreeMap;
use std::path::Path;

fn view(root: &Path, sweeps: usize) -> NuScenesView {
    NuScenesView { dataroot: root.to_path_buf(), version: "v1.0-synth".into(), split: "all".into(), sweeps, point_labels: true }
}

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().unwrap() != "synth.json" {
                out.insert(p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn same_seed_gives_byte_identical_trees() {
    let base = common::scratch("synth-determinism");
    let sim = SynthConfig {
        seed: 11,
        scenes: 2,
        scene_seconds: 1.0,
        sweeps_per_keyframe: 1,
        beams: 32,
        beam_drop: 0.0,
        occlusion: Occlusion::Heavy,
        world_version: 1,
    };
    let bar = indicatif::ProgressBar::hidden();
    write_tree(&TreeSpec { out: base.join("a"), version: "v1.0-x".into(), sim: sim.clone() }, &bar).unwrap();
    // The second run uses one thread: output must not depend on the thread count.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    pool.install(|| write_tree(&TreeSpec { out: base.join("b"), version: "v1.0-x".into(), sim: sim.clone() }, &bar).unwrap());
    let (a, b) = (files(&base.join("a")), files(&base.join("b")));
    assert!(a.len() > 20);
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(v == &b[k], "{k} differs");
    }
    let other = SynthConfig { seed: 12, ..sim };
    write_tree(&TreeSpec { out: base.join("c"), version: "v1.0-x".into(), sim: other }, &bar).unwrap();
    let c = files(&base.join("c"));
    assert!(a.iter().any(|(k, v)| c.get(k).map(|w| w != v).unwrap_or(true)), "a different seed changes the world");
}

#[test]
fn labels_agree_with_the_geometry() {
    let root = common::small_world();
    let src = NuScenesSource::open(view(&root, 1)).unwrap();
    assert!(src.len() >= 6);
    let (mut checked_instances, mut occluded_objects) = (0, 0);
    for i in 0..src.len() {
        let s = src.load(i).unwrap();
        let n = s.points.len();
        assert!((15_000..45_000).contains(&n), "scan {i}: {n} points");
        let sem = s.semantic.as_ref().unwrap();
        let pan = s.panoptic.as_ref().unwrap();
        assert_eq!(sem.len(), n);
        // Points of each instance, from the panoptic labels.
        let mut by_inst: BTreeMap<u16, Vec<[f64; 3]>> = BTreeMap::new();
        for ((p, &l), &c) in s.points.iter().zip(pan).zip(sem) {
            assert_eq!((l / 1000) as u8, c, "panoptic category = lidarseg label");
            if l % 1000 > 0 {
                by_inst.entry(l % 1000).or_default().push([p[0] as f64, p[1] as f64, p[2] as f64]);
            }
        }
        // The instance ↔ annotation map from truth/instances.json.
        let idx: BTreeMap<String, BTreeMap<String, String>> =
            serde_json::from_slice(&std::fs::read(root.join("truth/instances.json")).unwrap()).unwrap();
        let inst_of: BTreeMap<String, u16> = idx[&s.scene].iter().map(|(k, v)| (v.clone(), k.parse().unwrap())).collect();
        for a in &s.boxes {
            let id = inst_of[&a.instance];
            let pts = by_inst.get(&id).map(|v| v.as_slice()).unwrap_or(&[]);
            assert_eq!(a.num_lidar_pts as usize, pts.len(), "num_lidar_pts is the ray hits on the object");
            for p in pts {
                assert!(a.bbox.contains_margin(*p, 0.05), "instance point {p:?} outside its box {:?}", a.bbox);
            }
            checked_instances += 1;
            if pts.is_empty() {
                occluded_objects += 1;
            }
        }
        // Truth surfaces: dense samples inside the boxes, also for objects the LiDAR did not see.
        let truth = std::fs::read(root.join(format!("truth/{}.bin", s.id))).unwrap();
        assert_eq!(truth.len() % 16, 0);
        let mut truth_by: BTreeMap<u16, usize> = BTreeMap::new();
        for rec in truth.chunks_exact(16) {
            let f = |k: usize| f32::from_le_bytes([rec[4 * k], rec[4 * k + 1], rec[4 * k + 2], rec[4 * k + 3]]) as f64;
            let id = u32::from_le_bytes([rec[12], rec[13], rec[14], rec[15]]) as u16;
            *truth_by.entry(id).or_default() += 1;
            if let Some(a) = s.boxes.iter().find(|a| inst_of[&a.instance] == id) {
                assert!(a.bbox.contains_margin([f(0), f(1), f(2)], 0.05));
            }
        }
        for a in &s.boxes {
            let id = inst_of[&a.instance];
            let t = truth_by.get(&id).copied().unwrap_or(0);
            assert!(t > 0, "object {id} ({} hits) has no truth samples", a.num_lidar_pts);
        }
    }
    assert!(checked_instances > 100);
    assert!(occluded_objects > 0, "some annotated objects are fully hidden: occlusion happens");
}

#[test]
fn merged_sweeps_line_up_with_the_keyframe() {
    let root = common::small_world();
    let src = NuScenesSource::open(view(&root, 3)).unwrap();
    let i = src.len() / 3 + 1; // not the first keyframe of a scene: it has earlier sweeps
    let s = src.load(i).unwrap();
    let key: Vec<[f32; 3]> = s.points.iter().filter(|p| p[4] == 0.0).map(|p| [p[0], p[1], p[2]]).collect();
    let past: Vec<[f32; 3]> = s.points.iter().filter(|p| p[4] > 0.0).map(|p| [p[0], p[1], p[2]]).collect();
    assert!(past.len() > key.len(), "3 sweeps: keyframe + 2 earlier");
    let lags: std::collections::BTreeSet<u32> = s.points.iter().map(|p| (p[4] * 1000.0).round() as u32).collect();
    assert_eq!(lags.len(), 3, "{lags:?}");
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&key).unwrap();
    let aligned = |pts: &[[f32; 3]]| {
        let close: Vec<&[f32; 3]> = pts.iter().filter(|q| (q[0] * q[0] + q[1] * q[1]) < 30.0 * 30.0).collect();
        let near =
            close.iter().filter(|q| tree.query(q).nearest_one::<SquaredEuclidean<f32>>().execute().distance < 0.3 * 0.3).count();
        near as f64 / close.len().max(1) as f64
    };
    // The same earlier sweeps without motion compensation (raw sensor-frame coordinates).
    let db = &src.db;
    let sd = db.lidar_of(src.samples[i]).unwrap();
    let chain = ghostpoint::data::nuscenes::sweeps::sweep_chain(db, db.idx.sample_data[&sd.token], 3).unwrap();
    let raw: Vec<[f32; 3]> = chain[1..]
        .iter()
        .flat_map(|c| ghostpoint::data::pcd::read(&c.path).unwrap().0.into_iter().map(|p| [p[0], p[1], p[2]]))
        .collect();
    let (good, naive) = (aligned(&past), aligned(&raw));
    // Ground rings land elsewhere when the sensor moves, so not every point has a twin; but motion
    // compensation must align far more of them than leaving the sweeps where they were.
    assert!(good > 0.6 && good > naive + 0.1, "aligned: compensated {good:.3}, raw {naive:.3}");
}

#[test]
fn devkit_scene_names_splits_and_link_checks() {
    let root = common::small_world();
    let db = NuScenesDb::load(&root, "v1.0-synth").unwrap();
    assert_eq!(db.scene.len(), 3);
    let train = db.split_scenes("train").unwrap();
    let val = db.split_scenes("val").unwrap();
    assert_eq!(train.len() + val.len(), 3);
    assert!(!val.is_empty());
    assert_eq!(db.lidarseg.len(), db.sample.len());
    assert_eq!(db.map.len(), 3);
    for m in &db.map {
        let png = std::fs::read(root.join(&m.filename)).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
