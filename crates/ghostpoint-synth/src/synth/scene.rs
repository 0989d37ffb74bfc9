//! The timeline of a scene: keyframes every 500 ms with evenly spaced sweeps between them; for each
//! frame the ego pose, the objects' boxes, attributes and primitives at that time, one LiDAR sweep,
//! and the per-object hit counts and visibilities.
use crate::data::classes::category_index;
use crate::synth::bvh::Bvh;
use crate::synth::lidar::{self, FrameWorld, Sensor, SensorModel, AZIMUTH_STEPS};
use crate::synth::objects::Posture;
use crate::synth::world::{self, stream, AttrRule, Layout, WorldObject};
use crate::synth::{lidar_to_ego, truth, ObjectState, SynthConfig, SynthFrame, SynthObject, SynthScene};
use crate::error::{Error, Result};
use crate::geom::boxes::Box3d;
use crate::geom::transform::{Pose, Quat};
use crate::util::rng::{derive_seed, Rng};
use rayon::prelude::*;

/// Timestamp of the first frame of scene 0, µs (nuScenes-like epoch).
pub const EPOCH_US: i64 = 1_532_402_927_647_951;
/// Scene `i` starts `i` hours after scene 0, µs.
pub const SCENE_OFFSET_US: i64 = 3_600_000_000;
/// Keyframe period, µs (2 Hz).
pub const KEYFRAME_PERIOD_US: i64 = 500_000;
/// Objects within this horizontal distance of the ego are annotated, m.
pub const ANNOTATION_RANGE_M: f64 = 80.0;
/// Objects within this distance are put into the frame's BVH (beyond the annotation range plus the
/// largest half length, so every annotated object and everything in front of it is there), m.
const CULL_RANGE_M: f64 = ANNOTATION_RANGE_M + 10.0;

/// Frame times of a scene: (µs since the scene start, is keyframe).
pub fn frame_times(cfg: &SynthConfig) -> Vec<(i64, bool)> {
    let n_key = (world::scene_duration(cfg) * 2.0).round() as i64;
    let per = cfg.sweeps_per_keyframe as i64 + 1;
    let mut v = Vec::with_capacity((n_key * per) as usize);
    for k in 0..n_key {
        for j in 0..per {
            v.push((k * KEYFRAME_PERIOD_US + j * KEYFRAME_PERIOD_US / per, j == 0));
        }
    }
    v
}

/// Start timestamp of scene `index`, µs.
pub fn scene_start_us(index: usize) -> i64 {
    EPOCH_US + index as i64 * SCENE_OFFSET_US
}

/// Seconds since the scene start of a relative timestamp (the one conversion used everywhere, so
/// that rebuilt primitives match the simulated ones bit for bit).
pub fn seconds(rel_us: i64) -> f64 {
    rel_us as f64 * 1e-6
}

/// Ego → global at time `t`.
pub fn ego_pose(layout: &Layout, t: f64) -> Pose {
    let st = layout.ego.state(layout.road(), t);
    let z = layout.ground.height(st.xy[0], st.xy[1]);
    Pose::new(Quat::from_yaw(st.yaw), [st.xy[0], st.xy[1], z])
}

/// An object's global box (with velocity) and speed at time `t`.
pub fn object_box(layout: &Layout, obj: &WorldObject, t: f64) -> (Box3d, f64) {
    let st = obj.path.state(layout.road(), t);
    let size = obj.model.size;
    let z = layout.ground.height(st.xy[0], st.xy[1]) + 0.5 * size[2];
    let mut b = Box3d::new([st.xy[0], st.xy[1], z], size, st.yaw);
    b.velocity = st.velocity;
    (b, st.speed)
}

/// The nuScenes attribute of an object moving at `speed` m/s.
pub fn attribute(obj: &WorldObject, speed: f64) -> &'static str {
    let moving = speed > 0.2;
    match obj.attr {
        AttrRule::Parked => "vehicle.parked",
        AttrRule::Driven if moving => "vehicle.moving",
        AttrRule::Driven => "vehicle.stopped",
        AttrRule::Cycle if obj.model.rider => "cycle.with_rider",
        AttrRule::Cycle => "cycle.without_rider",
        AttrRule::Pedestrian if obj.model.posture == Posture::Sitting => "pedestrian.sitting_lying_down",
        AttrRule::Pedestrian if moving => "pedestrian.moving",
        AttrRule::Pedestrian => "pedestrian.standing",
        AttrRule::None => "",
    }
}

/// An object placed into a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Placed {
    /// Index into the layout's objects.
    pub object: usize,
    /// Global box at the frame time.
    pub bbox: Box3d,
    /// Speed, m/s.
    pub speed: f64,
    /// Its primitives in the frame BVH's primitive list.
    pub prims: std::ops::Range<usize>,
}

/// The objects' primitives at time `t` within `range` m of `center` (global xy): the BVH and the
/// placed objects.
pub fn frame_objects(layout: &Layout, t: f64, center: [f64; 2], range: f64) -> (Bvh, Vec<Placed>) {
    let mut prims = Vec::new();
    let mut placed = Vec::new();
    for (i, obj) in layout.objects.iter().enumerate() {
        let (b, speed) = object_box(layout, obj, t);
        if (b.center[0] - center[0]).hypot(b.center[1] - center[1]) > range {
            continue;
        }
        let start = prims.len();
        let category = category_index(obj.model.category).unwrap_or(0);
        obj.model.primitives(b.center, b.yaw, t, category, i as u32 + 1, &mut prims);
        placed.push(Placed { object: i, bbox: b, speed, prims: start..prims.len() });
    }
    (Bvh::build(prims), placed)
}

/// Simulate scene `index` of the world described by `cfg`.
pub fn simulate_scene(cfg: &SynthConfig, index: usize) -> Result<SynthScene> {
    simulate_scene_with(cfg, index, AZIMUTH_STEPS)
}

/// [`simulate_scene`] with a chosen azimuth resolution (tests use fewer steps to stay fast).
pub(crate) fn simulate_scene_with(cfg: &SynthConfig, index: usize, azimuth_steps: usize) -> Result<SynthScene> {
    simulate_scene_with_sensor(cfg, index, &SensorModel::Hdl32e { azimuth_steps })
}

/// Simulate scene `index` scanned by `model`. Points are in that sensor's frame; the sensor → ego
/// calibration is [`lidar_to_ego`] for the HDL-32E and the [`lidar::TopLaser`]'s extrinsic for it.
/// The layout, timeline and objects do not depend on the sensor.
pub fn simulate_scene_with_sensor(cfg: &SynthConfig, index: usize, model: &SensorModel) -> Result<SynthScene> {
    cfg.validate()?;
    if let SensorModel::Top(top) = model {
        top.validate()?;
    }
    if index >= cfg.scenes {
        return Err(Error::config("scenes", format!("scene index {index} is out of range for {} scenes", cfg.scenes)));
    }
    let layout = world::generate(cfg, index);
    let idx = index as u64;
    let mut sensor_rng = Rng::derived(cfg.seed, &[idx, stream::SENSOR]);
    let (sensor, calib) = match model {
        SensorModel::Hdl32e { azimuth_steps } => {
            (Sensor::new(cfg.beams, cfg.beam_drop, *azimuth_steps, &mut sensor_rng), lidar_to_ego())
        }
        SensorModel::Top(top) => (Sensor::top(top, cfg.beam_drop, &mut sensor_rng), top.extrinsic),
    };
    let start = scene_start_us(index);
    let mut frames = Vec::new();
    for (fi, (rel_us, is_keyframe)) in frame_times(cfg).into_iter().enumerate() {
        let t = seconds(rel_us);
        let ego = ego_pose(&layout, t);
        let sensor_pose = ego.compose(&calib);
        let ego_xy = [ego.translation[0], ego.translation[1]];
        let (dynamic, placed) = frame_objects(&layout, t, ego_xy, CULL_RANGE_M);
        let fw = FrameWorld { ground: &layout.ground, statics: &layout.statics, dynamic: &dynamic };
        let sweep_seed = derive_seed(cfg.seed, &[idx, stream::SWEEP, fi as u64]);
        let mut points = match model {
            SensorModel::Hdl32e { .. } => lidar::sweep(&sensor, &fw, &sensor_pose, sweep_seed),
            SensorModel::Top(top) => lidar::sweep_top(&sensor, top, &fw, &sensor_pose, sweep_seed),
        };
        if cfg.world_version >= 2 {
            let noise_beams = matches!(model, SensorModel::Hdl32e { .. }).then_some(sensor.beams.as_slice());
            super::labels::refine_sweep(cfg, &layout, idx, fi as u64, &sensor_pose, &placed, noise_beams, &mut points);
        }
        let mut hits = vec![0u32; layout.objects.len()];
        for p in &points {
            if p.instance > 0 {
                if let Some(h) = hits.get_mut(p.instance as usize - 1) {
                    *h += 1;
                }
            }
        }
        let annotated: Vec<_> = placed
            .iter()
            .filter(|p| (p.bbox.center[0] - ego_xy[0]).hypot(p.bbox.center[1] - ego_xy[1]) <= ANNOTATION_RANGE_M)
            .collect();
        let objects: Vec<ObjectState> = annotated
            .par_iter()
            .map(|p| {
                let prims = &dynamic.primitives()[p.prims.clone()];
                let obj = &layout.objects[p.object];
                ObjectState {
                    object: p.object as u32,
                    bbox: p.bbox,
                    attribute: attribute(obj, p.speed),
                    num_lidar_pts: hits[p.object],
                    visibility: truth::visibility(&fw, sensor_pose.translation, prims),
                }
            })
            .collect();
        frames.push(SynthFrame { timestamp_us: start + rel_us, is_keyframe, ego_pose: ego, points, objects });
    }
    let objects = layout.objects.iter().map(|o| SynthObject { category: o.model.category, size: o.model.size }).collect();
    Ok(SynthScene { name: format!("scene-{:04}", index + 1), index, objects, frames })
}
