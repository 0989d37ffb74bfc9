//! Scene-level tests of the simulator: determinism, sensor geometry, occlusion by ray casting,
//! annotation consistency, ground truth surfaces, sensor options, configuration errors and timing.
use super::*;
use crate::data::classes::{category_index, DetClass};
use crate::synth::bvh::Bvh;
use crate::synth::ground::Ground;
use crate::synth::lidar::{full_elevation_deg, sweep, FrameWorld, Sensor, AZIMUTH_STEPS, MAX_RANGE_M};
use crate::synth::objects::{sample_model, Posture};
use crate::synth::primitives::{rot_z, Primitive, Shape, Surface};
use crate::synth::road::tests::test_road;
use crate::synth::scene::{frame_times, simulate_scene_with};
use crate::util::rng::Rng;
use std::collections::{BTreeMap, BTreeSet};

/// A short scene: 1 s (2 keyframes, 6 frames).
fn short_cfg(seed: u64) -> SynthConfig {
    SynthConfig { seed, scenes: 2, scene_seconds: 1.0, ..SynthConfig::default() }
}

fn range(p: &SimPoint) -> f64 {
    let [x, y, z] = p.xyz.map(|v| v as f64);
    (x * x + y * y + z * z).sqrt()
}

#[test]
fn same_seed_same_scene_for_any_thread_count() {
    let cfg = short_cfg(7);
    let a = simulate_scene_with(&cfg, 1, 360).expect("simulate");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let b = pool.install(|| simulate_scene_with(&cfg, 1, 360)).expect("simulate");
    assert!(a.frames.iter().map(|f| f.points.len()).sum::<usize>() > 1000);
    assert_eq!(a, b);
    let c = simulate_scene_with(&SynthConfig { seed: 8, ..cfg }, 1, 360).expect("simulate");
    assert_ne!(a.frames[0].points, c.frames[0].points, "another seed gives another scene");
}

#[test]
fn sensor_geometry_range_and_return_count() {
    let cfg = SynthConfig { scene_seconds: 0.5, sweeps_per_keyframe: 0, ..SynthConfig::default() };
    for index in [0, 3] {
        let scene = simulate_scene(&cfg, index).expect("simulate");
        let f = &scene.frames[0];
        let rings: BTreeSet<u8> = f.points.iter().map(|p| p.ring).collect();
        assert_eq!(rings.len(), 32, "scene {index}: rings {rings:?}");
        for p in &f.points {
            let [x, y, z] = p.xyz.map(|v| v as f64);
            let elev = z.atan2(x.hypot(y)).to_degrees();
            let want = full_elevation_deg(p.ring as usize);
            assert!((elev - want).abs() < 0.01, "ring {} at {elev}° (want {want}°)", p.ring);
            assert!(range(p) <= MAX_RANGE_M && range(p) >= 1.0);
            assert!(p.intensity >= 0.0 && p.intensity <= 255.0 && p.intensity.fract() == 0.0);
        }
        let n = f.points.len();
        assert!((25_000..=40_000).contains(&n), "scene {index}: {n} returns");
    }
    assert!((full_elevation_deg(0) + 30.67).abs() < 1e-9 && (full_elevation_deg(31) - 10.67).abs() < 1e-9);
}

/// A flat street with a car 20 m ahead of a sensor and a wall 10 m ahead at lateral offset `wall_y`:
/// hits on the car, hits on the wall, visibility of the car.
fn wall_world_hits(wall_y: f64) -> (usize, usize, f32) {
    let road = test_road();
    let ground = Ground::flat(road.clone());
    let wall = Primitive::new(
        Shape::Cuboid { half: [0.15, 3.0, 1.5] },
        rot_z(0.0),
        [road.origin[0] + 10.0, wall_y, 1.5],
        Surface { category: category_index("static.manmade").unwrap_or(0), instance: 0, reflectivity: 0.2, free_path: 0.0 },
    );
    let statics = Bvh::build(vec![wall]);
    let car = sample_model(&mut Rng::new(1), DetClass::Car, "vehicle.car", false, Posture::Standing);
    let mut prims = Vec::new();
    car.primitives([road.origin[0] + 20.0, 0.0, 0.5 * car.size[2]], 0.3, 0.0, 17, 1, &mut prims);
    let dynamic = Bvh::build(prims);
    let world = FrameWorld { ground: &ground, statics: &statics, dynamic: &dynamic };
    let sensor = Sensor::new(32, 0.0, AZIMUTH_STEPS, &mut Rng::new(0));
    let pose = Pose::new(Quat::IDENTITY, [road.origin[0], 0.0, LIDAR_HEIGHT_M]);
    let pts = sweep(&sensor, &world, &pose, 5);
    let on_car = pts.iter().filter(|p| p.instance == 1).count();
    let on_wall = pts.iter().filter(|p| p.category == 28).count();
    (on_car, on_wall, truth::visibility(&world, pose.translation, dynamic.primitives()))
}

#[test]
fn occlusion_comes_from_the_rays() {
    // Wall (6 m wide, 3 m tall) between the sensor and the car: no hits on the car.
    let (car, wall, vis) = wall_world_hits(0.0);
    assert_eq!(car, 0, "the wall must hide the car");
    assert!(wall > 100);
    assert_eq!(vis, 0.0);
    // Moved aside, the same car is seen.
    let (car, _, vis) = wall_world_hits(8.0);
    assert!(car > 40, "only {car} hits on the unoccluded car");
    assert!(vis > 0.9, "visibility {vis} of the unoccluded car");
    // Half in the way: part of the car is hidden.
    let (_, _, vis) = wall_world_hits(3.0);
    assert!(vis > 0.1 && vis < 0.9, "visibility {vis} of the half-hidden car");
}

#[test]
fn annotations_match_points_and_boxes() {
    let cfg = short_cfg(3);
    let scene = simulate_scene_with(&cfg, 0, 720).expect("simulate");
    assert_eq!(scene.frames.len(), 6);
    assert!(scene.frames[0].is_keyframe && scene.frames[3].is_keyframe && !scene.frames[1].is_keyframe);
    let mut seen_objects = 0;
    for f in &scene.frames {
        let to_global = f.ego_pose.compose(&lidar_to_ego());
        let mut counts: BTreeMap<u32, u32> = BTreeMap::new();
        for p in f.points.iter().filter(|p| p.instance > 0) {
            *counts.entry(p.instance - 1).or_default() += 1;
        }
        let listed: BTreeMap<u32, &ObjectState> = f.objects.iter().map(|o| (o.object, o)).collect();
        for (obj, n) in &counts {
            let st = listed.get(obj).unwrap_or_else(|| panic!("object {obj} has points but is not annotated"));
            assert_eq!(st.num_lidar_pts, *n);
        }
        for st in &f.objects {
            assert_eq!(st.num_lidar_pts, counts.get(&st.object).copied().unwrap_or(0));
            assert!((0.0..=1.0).contains(&st.visibility));
            let d = (st.bbox.center[0] - f.ego_pose.translation[0]).hypot(st.bbox.center[1] - f.ego_pose.translation[1]);
            assert!(d <= 80.0);
            let obj = &scene.objects[st.object as usize];
            assert_eq!(obj.size, [st.bbox.size[0], st.bbox.size[1], st.bbox.size[2]]);
            if st.num_lidar_pts > 20 {
                assert!(st.visibility > 0.0, "{st:?} has points but no visibility");
                seen_objects += 1;
            }
        }
        for p in f.points.iter().filter(|p| p.instance > 0) {
            let st = listed[&(p.instance - 1)];
            let q = to_global.apply(p.xyz.map(|v| v as f64));
            assert!(st.bbox.contains_margin(q, 0.05 + 1e-4), "point {q:?} outside {:?}", st.bbox);
            assert_eq!(p.category, category_index(scene.objects[st.object as usize].category).unwrap_or(255));
        }
    }
    assert!(seen_objects > 10, "too few well-seen objects: {seen_objects}");
}

#[test]
fn sensor_and_objects_move_between_sweeps() {
    let cfg = short_cfg(11);
    let scene = simulate_scene_with(&cfg, 0, 90).expect("simulate");
    let mut checked = 0;
    for w in scene.frames.windows(2) {
        let dt = (w[1].timestamp_us - w[0].timestamp_us) as f64 * 1e-6;
        let before: BTreeMap<u32, &ObjectState> = w[0].objects.iter().map(|o| (o.object, o)).collect();
        for o in &w[1].objects {
            let Some(p) = before.get(&o.object) else { continue };
            let v = p.bbox.velocity;
            let moved = (o.bbox.center[0] - p.bbox.center[0]).hypot(o.bbox.center[1] - p.bbox.center[1]);
            let want = v[0].hypot(v[1]) * dt;
            let braking = (o.bbox.velocity[0].hypot(o.bbox.velocity[1]) - v[0].hypot(v[1])).abs() > 1e-9;
            if !braking {
                assert!((moved - want).abs() < 0.02 + 0.02 * want, "object {} moved {moved} m, expected {want} m", o.object);
                checked += usize::from(want > 0.1);
            }
            if p.attribute == "vehicle.parked" {
                assert_eq!(moved, 0.0);
            }
        }
    }
    assert!(checked > 20, "only {checked} moving objects checked");
    // The ego moves between sweeps at its path's speed (horizontal distance, no braking at the start).
    let layout = world::generate(&cfg, 0);
    let (f0, f1) = (&scene.frames[0], &scene.frames[1]);
    let dt = (f1.timestamp_us - f0.timestamp_us) as f64 * 1e-6;
    let v = layout.ego.state(layout.road(), 0.0).speed;
    let moved =
        (f1.ego_pose.translation[0] - f0.ego_pose.translation[0]).hypot(f1.ego_pose.translation[1] - f0.ego_pose.translation[1]);
    assert!(v > 0.0, "pick a seed whose ego drives");
    assert!((moved - v * dt).abs() < 0.01 + 0.02 * v * dt, "ego moved {moved} m at {v} m/s in {dt} s");
}

#[test]
fn categories_and_attributes_are_official() {
    let cfg = SynthConfig { scene_seconds: 1.0, ..SynthConfig::default() };
    let mut kinds = BTreeSet::new();
    for index in 0..4 {
        let layout = world::generate(&cfg, index);
        for o in &layout.objects {
            let class = DetClass::from_category(o.model.category).expect("a detection category");
            kinds.insert(class.name());
        }
    }
    assert!(kinds.len() >= 8, "only {kinds:?} in 4 scenes");
    let scene = simulate_scene_with(&short_cfg(0), 0, 90).expect("simulate");
    for st in scene.frames.iter().flat_map(|f| &f.objects) {
        let cat = scene.objects[st.object as usize].category;
        let ok = match DetClass::from_category(cat) {
            Some(DetClass::TrafficCone | DetClass::Barrier) => st.attribute.is_empty(),
            Some(DetClass::Bicycle | DetClass::Motorcycle) => st.attribute.starts_with("cycle."),
            Some(DetClass::Pedestrian) => st.attribute.starts_with("pedestrian."),
            Some(_) => st.attribute.starts_with("vehicle."),
            None => false,
        };
        assert!(ok, "{cat} with attribute {:?}", st.attribute);
        if st.attribute == "vehicle.moving" || st.attribute == "pedestrian.moving" {
            assert!(st.bbox.velocity[0].hypot(st.bbox.velocity[1]) > 0.2);
        }
    }
}

#[test]
fn truth_surface_lies_on_boxes_and_covers_hidden_sides() {
    let cfg = short_cfg(3);
    let scene = simulate_scene_with(&cfg, 0, 720).expect("simulate");
    let fi = 0;
    let f = &scene.frames[fi];
    let truth = truth_surface(&cfg, &scene, fi, 0.08);
    let to_sensor = f.ego_pose.compose(&lidar_to_ego()).inverse();
    let mut far_checked = 0;
    for st in &f.objects {
        let b = st.bbox.transformed(&to_sensor);
        let samples: Vec<[f64; 3]> = truth.iter().filter(|(_, o)| *o == st.object).map(|(p, _)| p.map(|v| v as f64)).collect();
        assert!(!samples.is_empty(), "no truth samples for object {}", st.object);
        for q in &samples {
            assert!(b.contains_margin(*q, 1e-3), "truth sample {q:?} outside {b:?}");
        }
        // The far side of a vehicle: the lower half of the box's vertical faces that face away from
        // the sensor (at the origin), away from their edges. No ray can reach it.
        let c = b.center;
        let dist = (c[0] * c[0] + c[1] * c[1]).sqrt();
        let (sy, cy) = b.yaw.sin_cos();
        let (hl, hw) = (0.5 * b.size[0], 0.5 * b.size[1]);
        // Sensor position in the box frame.
        let sx = -(cy * c[0] + sy * c[1]);
        let sy_ = -(-sy * c[0] + cy * c[1]);
        let far = |q: &[f64; 3]| {
            let (dx, dy) = (q[0] - c[0], q[1] - c[1]);
            let (lx, ly) = (cy * dx + sy * dy, -sy * dx + cy * dy);
            // Below the body's top deck (sedans' trunk lids sit at mid height).
            let low = q[2] < c[2] - 0.1;
            let on_x_face = |sign: f64| (lx - sign * hl).abs() < 0.05 && ly.abs() < hw - 0.15 && sign * (sx - sign * hl) < 0.0;
            let on_y_face = |sign: f64| (ly - sign * hw).abs() < 0.05 && lx.abs() < hl - 0.15 && sign * (sy_ - sign * hw) < 0.0;
            low && (on_x_face(1.0) || on_x_face(-1.0) || on_y_face(1.0) || on_y_face(-1.0))
        };
        let far_truth = samples.iter().filter(|q| far(q)).count();
        let pts: Vec<[f64; 3]> =
            f.points.iter().filter(|p| p.instance == st.object + 1).map(|p| p.xyz.map(|v| v as f64)).collect();
        let vehicle = scene.objects[st.object as usize].category.starts_with("vehicle.") && b.size[0] > 3.5;
        if vehicle && pts.len() > 30 && dist > 5.0 {
            let far_pts = pts.iter().filter(|q| far(q)).count();
            assert!(far_truth > 10, "object {}: no truth samples on the far side", st.object);
            assert_eq!(far_pts, 0, "object {}: {far_pts} of {} points on the far side", st.object, pts.len());
            far_checked += 1;
        }
    }
    assert!(far_checked > 5, "only {far_checked} objects checked");
    // Bad input is reported, not panicked on.
    assert!(truth::try_truth_surface(&cfg, &scene, 99, 0.08).is_err());
    assert!(truth::try_truth_surface(&cfg, &scene, 0, 0.0).is_err());
    assert!(truth_surface(&SynthConfig { seed: 4, ..cfg.clone() }, &scene, 0, 0.08).is_empty());
}

#[test]
fn sixteen_beams_and_dead_beams() {
    let rings = |cfg: &SynthConfig| -> BTreeSet<u8> {
        let s = simulate_scene_with(cfg, 0, 360).expect("simulate");
        s.frames.iter().flat_map(|f| f.points.iter().map(|p| p.ring)).collect()
    };
    let base = SynthConfig { scene_seconds: 0.5, sweeps_per_keyframe: 1, ..SynthConfig::default() };
    assert_eq!(rings(&base).len(), 32);
    let half = rings(&SynthConfig { beams: 16, ..base.clone() });
    assert_eq!(half, (0..16).collect::<BTreeSet<u8>>());
    let drop_cfg = SynthConfig { beam_drop: 0.3, ..base.clone() };
    let alive = Sensor::new(32, 0.3, 360, &mut Rng::derived(0, &[0, world::stream::SENSOR]));
    let want: BTreeSet<u8> = alive.beams.iter().map(|b| b.ring).collect();
    assert!(want.len() < 32 && want.len() > 10, "{} beams alive", want.len());
    assert_eq!(rings(&drop_cfg), want, "dead beams must lose whole rings, the others stay");
}

#[test]
fn timeline_and_config_errors() {
    let t = frame_times(&SynthConfig::default());
    assert_eq!(t.len(), 36);
    assert!(t.iter().filter(|f| f.1).map(|f| f.0).eq((0..12).map(|k| k * 500_000)));
    let t9 = frame_times(&SynthConfig { sweeps_per_keyframe: 9, ..SynthConfig::default() });
    assert!(t9.windows(2).all(|w| w[1].0 - w[0].0 == 50_000));
    let bad = [
        SynthConfig { beams: 24, ..SynthConfig::default() },
        SynthConfig { beam_drop: 1.0, ..SynthConfig::default() },
        SynthConfig { beam_drop: f64::NAN, ..SynthConfig::default() },
        SynthConfig { scene_seconds: 0.0, ..SynthConfig::default() },
        SynthConfig { scene_seconds: 1e6, ..SynthConfig::default() },
        SynthConfig { scenes: 0, ..SynthConfig::default() },
        SynthConfig { sweeps_per_keyframe: 100, ..SynthConfig::default() },
    ];
    for cfg in bad {
        let e = simulate_scene(&cfg, 0).expect_err("invalid config");
        assert_eq!(e.exit_code(), 2, "{e}");
    }
    assert!(simulate_scene(&SynthConfig::default(), 10).is_err(), "index beyond the scene count");
    let parsed: SynthConfig = serde_yaml::from_str("seed: 3\nocclusion: heavy\n").expect("yaml");
    assert_eq!(parsed.occlusion, Occlusion::Heavy);
    assert_eq!(parsed.scenes, 10);
    assert!(serde_yaml::from_str::<SynthConfig>("sed: 3\n").is_err());
}

#[test]
fn drivable_raster_matches_the_ground_labels() {
    let cfg = short_cfg(2);
    let scene = simulate_scene_with(&cfg, 0, 180).expect("simulate");
    let r = drivable_raster(&cfg, &scene, 0.5);
    assert!(r.width > 100 && r.height > 50);
    assert_eq!(r.drivable.len(), (r.width * r.height) as usize);
    let px = |x: f64, y: f64| {
        let col = ((x - r.origin_xy[0]) / r.resolution_m) as u32;
        let row = r.height - 1 - ((y - r.origin_xy[1]) / r.resolution_m) as u32;
        r.drivable[(row * r.width + col) as usize]
    };
    // Ground points labelled driveable are on drivable pixels (up to one pixel at the borders).
    let f = &scene.frames[0];
    let to_global = f.ego_pose.compose(&lidar_to_ego());
    let (mut agree, mut total) = (0, 0);
    for p in f.points.iter().filter(|p| p.category == 24 || p.category == 26) {
        let q = to_global.apply(p.xyz.map(|v| v as f64));
        total += 1;
        agree += usize::from((px(q[0], q[1]) == 255) == (p.category == 24));
    }
    assert!(agree as f64 > 0.97 * total as f64, "{agree} of {total}");
    assert_eq!(px(f.ego_pose.translation[0], f.ego_pose.translation[1]), 255);
    assert!(drivable_raster(&cfg, &scene, -1.0).drivable.is_empty());
}

#[test]
fn heavy_occlusion_hides_more() {
    let layout_stats = |occlusion: Occlusion| {
        let cfg = SynthConfig { occlusion, scene_seconds: 1.0, ..SynthConfig::default() };
        (0..4)
            .map(|i| world::generate(&cfg, i))
            .fold((0, 0), |acc, l| (acc.0 + l.objects.len(), acc.1 + l.statics.primitives().len()))
    };
    let (n_obj, n_static) = layout_stats(Occlusion::Normal);
    let (h_obj, h_static) = layout_stats(Occlusion::Heavy);
    assert!(h_obj > n_obj && h_static > n_static, "objects {n_obj} -> {h_obj}, stuff {n_static} -> {h_static}");
}

/// Timing of the default world (10 scenes × 6 s × 3 frames per keyframe period). Run with
/// `cargo test --lib data::synth::tests::time_default_world -- --ignored --nocapture` (set
/// `SYNTH_HEAVY=1` for heavy occlusion).
#[test]
#[ignore]
fn time_default_world() {
    let heavy = std::env::var("SYNTH_HEAVY").is_ok();
    let cfg = SynthConfig { occlusion: if heavy { Occlusion::Heavy } else { Occlusion::Normal }, ..SynthConfig::default() };
    let t0 = std::time::Instant::now();
    let (mut frames, mut points) = (0usize, 0usize);
    for i in 0..cfg.scenes {
        let s = simulate_scene(&cfg, i).expect("simulate");
        frames += s.frames.len();
        points += s.frames.iter().map(|f| f.points.len()).sum::<usize>();
        let objs: usize = s.frames.iter().map(|f| f.objects.len()).sum();
        eprintln!(
            "{}: {} frames, {:.0} points/sweep, {:.1} objects/frame",
            s.name,
            s.frames.len(),
            s.frames.iter().map(|f| f.points.len()).sum::<usize>() as f64 / s.frames.len() as f64,
            objs as f64 / s.frames.len() as f64
        );
    }
    let dt = t0.elapsed().as_secs_f64();
    eprintln!(
        "{} scenes, {frames} sweeps in {dt:.2} s: {:.1} ms/sweep, {:.0} points/sweep, {} threads",
        cfg.scenes,
        1e3 * dt / frames as f64,
        points as f64 / frames as f64,
        rayon::current_num_threads()
    );
}

/// Where the time of a frame goes (one default scene). Run with
/// `cargo test --lib data::synth::tests::time_frame_parts -- --ignored --nocapture`.
#[test]
#[ignore]
fn time_frame_parts() {
    use crate::synth::scene::{ego_pose, frame_objects};
    let cfg = SynthConfig::default();
    let t0 = std::time::Instant::now();
    let layout = world::generate(&cfg, 0);
    let t_layout = t0.elapsed().as_secs_f64();
    let sensor = Sensor::new(32, 0.0, AZIMUTH_STEPS, &mut Rng::new(0));
    let (mut t_obj, mut t_sweep, mut t_vis, mut n_pts, mut n_vis) = (0.0, 0.0, 0.0, 0, 0);
    let frames = 12;
    for fi in 0..frames {
        let t = 0.5 * fi as f64;
        let ego = ego_pose(&layout, t);
        let pose = ego.compose(&lidar_to_ego());
        let a = std::time::Instant::now();
        let (dynamic, placed) = frame_objects(&layout, t, [ego.translation[0], ego.translation[1]], 90.0);
        t_obj += a.elapsed().as_secs_f64();
        let fw = FrameWorld { ground: &layout.ground, statics: &layout.statics, dynamic: &dynamic };
        let a = std::time::Instant::now();
        n_pts += sweep(&sensor, &fw, &pose, fi as u64).len();
        t_sweep += a.elapsed().as_secs_f64();
        let a = std::time::Instant::now();
        for p in &placed {
            let _ = truth::visibility(&fw, pose.translation, &dynamic.primitives()[p.prims.clone()]);
            n_vis += 1;
        }
        t_vis += a.elapsed().as_secs_f64();
    }
    let f = frames as f64;
    eprintln!(
        "layout {:.1} ms; per frame: objects+BVH {:.1} ms, sweep {:.1} ms ({} pts), visibility {:.1} ms ({} objects, serial)",
        1e3 * t_layout,
        1e3 * t_obj / f,
        1e3 * t_sweep / f,
        n_pts / frames,
        1e3 * t_vis / f,
        n_vis / frames
    );
}

#[test]
#[ignore]
fn time_ray_parts() {
    use crate::synth::scene::{ego_pose, frame_objects};
    let cfg = SynthConfig::default();
    let layout = world::generate(&cfg, 0);
    let ego = ego_pose(&layout, 1.0);
    let pose = ego.compose(&lidar_to_ego());
    let (dynamic, _) = frame_objects(&layout, 1.0, [ego.translation[0], ego.translation[1]], 90.0);
    let rot = pose.rotation.to_mat();
    let o = pose.translation;
    let mut dirs = Vec::new();
    for a in 0..AZIMUTH_STEPS {
        let az = std::f64::consts::TAU * a as f64 / AZIMUTH_STEPS as f64;
        for i in 0..32 {
            let e = full_elevation_deg(i).to_radians();
            dirs.push(crate::geom::transform::mat_vec(&rot, [e.cos() * az.cos(), e.cos() * az.sin(), e.sin()]));
        }
    }
    let time = |name: &str, f: &dyn Fn(Vec3) -> bool| {
        let a = std::time::Instant::now();
        let n = dirs.iter().filter(|d| f(**d)).count();
        eprintln!("{name}: {:.1} ms serial, {n} hits", 1e3 * a.elapsed().as_secs_f64());
    };
    use crate::geom::transform::Vec3;
    time("statics", &|d| layout.statics.cast(o, d, 1.0, 70.0).is_some());
    time("dynamic", &|d| dynamic.cast(o, d, 1.0, 70.0).is_some());
    time("ground", &|d| layout.ground.intersect(o, d, 1.0, 70.0).is_some());
    eprintln!("{} static prims, {} dynamic prims", layout.statics.primitives().len(), dynamic.primitives().len());
}

#[test]
#[ignore]
fn category_histogram() {
    let cfg = SynthConfig { scenes: 10, scene_seconds: 0.5, sweeps_per_keyframe: 0, ..SynthConfig::default() };
    for occ in [Occlusion::Normal, Occlusion::Heavy] {
        let cfg = SynthConfig { occlusion: occ, ..cfg.clone() };
        let mut h: BTreeMap<u8, usize> = BTreeMap::new();
        let mut n = 0;
        let mut vis = Vec::new();
        for i in 0..cfg.scenes {
            let s = simulate_scene(&cfg, i).expect("sim");
            for p in &s.frames[0].points {
                *h.entry(p.category).or_default() += 1;
                n += 1;
            }
            vis.extend(s.frames[0].objects.iter().map(|o| o.visibility));
            let int: Vec<f32> = s.frames[0].points.iter().map(|p| p.intensity).collect();
            eprintln!(
                "scene {i}: {} pts, {} objects, mean intensity {:.1}",
                int.len(),
                s.frames[0].objects.len(),
                int.iter().sum::<f32>() / int.len() as f32
            );
        }
        for (c, k) in &h {
            eprintln!(
                "{occ:?} {:>40}: {:5.1}%",
                crate::data::classes::NUSCENES_CATEGORIES[*c as usize].0,
                100.0 * *k as f64 / n as f64
            );
        }
        let bins = [0.4, 0.6, 0.8, 1.01];
        let mut counts = [0; 4];
        for v in &vis {
            counts[bins.iter().position(|b| v < b).unwrap_or(3)] += 1;
        }
        eprintln!("{occ:?} visibility bins v0-40/40-60/60-80/80-100: {counts:?}");
    }
}

#[test]
#[ignore]
fn misses_per_beam() {
    use crate::synth::scene::{ego_pose, frame_objects};
    let cfg = SynthConfig::default();
    let mut miss = [0usize; 32];
    let mut dropped = 0usize;
    for i in 0..4 {
        let layout = world::generate(&cfg, i);
        let ego = ego_pose(&layout, 0.0);
        let pose = ego.compose(&lidar_to_ego());
        let (dynamic, _) = frame_objects(&layout, 0.0, [ego.translation[0], ego.translation[1]], 90.0);
        let fw = FrameWorld { ground: &layout.ground, statics: &layout.statics, dynamic: &dynamic };
        let rot = pose.rotation.to_mat();
        for a in 0..AZIMUTH_STEPS {
            let az = std::f64::consts::TAU * a as f64 / AZIMUTH_STEPS as f64;
            for (b, m) in miss.iter_mut().enumerate() {
                let e = full_elevation_deg(b).to_radians();
                let d = crate::geom::transform::mat_vec(&rot, [e.cos() * az.cos(), e.cos() * az.sin(), e.sin()]);
                if fw.cast(pose.translation, d, 1.0, 70.0).is_none() {
                    *m += 1;
                }
            }
        }
        let pts = sweep(&Sensor::new(32, 0.0, AZIMUTH_STEPS, &mut Rng::new(0)), &fw, &pose, 1).len();
        let hits = 32 * AZIMUTH_STEPS - miss.iter().sum::<usize>() / (i + 1);
        dropped += hits.saturating_sub(pts);
    }
    eprintln!(
        "miss fraction per beam: {:?}",
        miss.iter().map(|m| (100.0 * *m as f64 / (4 * AZIMUTH_STEPS) as f64).round()).collect::<Vec<_>>()
    );
    eprintln!("approx dropped per sweep {}", dropped / 4);
}

/// Writes a bird's-eye view of a keyframe (points coloured by category, truth samples in white) to
/// `$SYNTH_BEV` (a PNG path) for eyeballing.
#[test]
#[ignore]
fn render_bev() {
    let Ok(path) = std::env::var("SYNTH_BEV") else { return };
    let occlusion = if std::env::var("SYNTH_HEAVY").is_ok() { Occlusion::Heavy } else { Occlusion::Normal };
    let cfg = SynthConfig { scene_seconds: 0.5, sweeps_per_keyframe: 0, occlusion, ..SynthConfig::default() };
    let scene = simulate_scene(&cfg, 1).expect("simulate");
    let (w, h, res) = (1000usize, 1000usize, 0.08f32);
    let mut img = vec![0u8; w * h * 3];
    let mut put = |x: f32, y: f32, c: [u8; 3]| {
        let (col, row) = ((x / res + w as f32 / 2.0) as isize, (h as f32 / 2.0 - y / res) as isize);
        if col >= 0 && row >= 0 && (col as usize) < w && (row as usize) < h {
            let i = 3 * (row as usize * w + col as usize);
            img[i..i + 3].copy_from_slice(&c);
        }
    };
    for (p, _) in truth_surface(&cfg, &scene, 0, 0.1) {
        put(p[0], p[1], [90, 90, 90]);
    }
    for p in &scene.frames[0].points {
        let c = match p.category {
            24 => [60, 60, 160],
            26 => [160, 60, 160],
            27 => [120, 90, 40],
            28 => [200, 200, 0],
            30 => [0, 180, 0],
            2..=8 => [255, 0, 0],
            12 | 9 => [255, 128, 0],
            _ => [0, 220, 255],
        };
        put(p.xyz[0], p.xyz[1], c);
    }
    let file = std::fs::File::create(&path).expect("create");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.write_header().expect("header").write_image_data(&img).expect("write");
}

/// World version 2 is version 1 plus its label rules: the same returns in the same order (with noise
/// returns appended), terrain relabelled flat.other only in forecourts, instances cleared only where
/// two boxes overlap; version 1 has none of them.
#[test]
fn world_version_2_adds_forecourts_noise_and_overlap_voids() {
    let v1 = SynthConfig { world_version: 1, ..short_cfg(11) };
    let v2 = SynthConfig { world_version: 2, ..short_cfg(11) };
    let (a, b) = (simulate_scene_with(&v1, 0, 720).unwrap(), simulate_scene_with(&v2, 0, 720).unwrap());
    let (terrain, other, noise) = (category_index("flat.terrain").unwrap(), category_index("flat.other").unwrap(), 0u8);
    let layout = crate::synth::world::generate(&v2, 0);
    let (mut n_other, mut n_noise, mut n_void) = (0, 0, 0);
    for (fa, fb) in a.frames.iter().zip(&b.frames) {
        let n = fa.points.len();
        assert!(fa.points.iter().all(|p| p.category != other && p.category != noise), "v1 has no flat.other or noise");
        // Noise: NOISE_SHARE of the returns, appended, all labelled noise, in the sensor's field.
        let extra = &fb.points[n..];
        assert_eq!(extra.len(), (n as f64 * labels::NOISE_SHARE).round() as usize);
        assert!(extra.iter().all(|p| p.category == noise && p.instance == 0 && p.range >= 1.5 && p.range <= 30.0));
        n_noise += extra.len();
        let pose = fb.ego_pose.compose(&lidar_to_ego());
        for (p, q) in fa.points.iter().zip(&fb.points[..n]) {
            assert_eq!((p.xyz, p.ring, p.intensity), (q.xyz, q.ring, q.intensity));
            if p.category != q.category {
                // Only terrain → flat.other, and only in a forecourt.
                assert_eq!((p.category, q.category), (terrain, other));
                let g = pose.apply([p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64]);
                let (s, d) = layout.road().to_road(g[0], g[1]);
                assert!(labels::is_forecourt(&v2, layout.road(), 0, s, d));
                n_other += 1;
            }
            if p.instance != q.instance {
                assert_eq!(q.instance, 0);
                n_void += 1;
            }
        }
    }
    assert!(n_other > 100 && n_noise > 100, "flat.other {n_other}, noise {n_noise}");
    // Overlapping boxes are rare on ordinary streets (the rule itself: `labels::tests`).
    assert!(n_void < 50, "{n_void}");
}

#[test]
fn a_synth_json_without_world_version_is_version_1() {
    let c: SynthConfig = serde_json::from_str(r#"{"seed": 3, "scenes": 2}"#).unwrap();
    assert_eq!((c.world_version, SynthConfig::default().world_version), (1, WORLD_VERSION));
    assert!(SynthConfig { world_version: 3, ..Default::default() }.validate().unwrap_err().to_string().contains("world_version"));
}
