//! The synthetic world behind `ghostpoint synth`: streets with buildings, walls, poles, trees, parked
//! and moving objects of the 10 nuScenes detection classes, scanned by a ray-cast spinning LiDAR with
//! nuScenes' HDL-32E geometry (or, with [`scene::simulate_scene_with_sensor`], a Waymo-like 64-beam
//! TOP laser, [`lidar::TopLaser`]). This module is the in-memory simulator; the nuScenes tree writer
//! and the Waymo segment writer consume [`SynthScene`]s.
//!
//! Frames: global (each scene's world at its own x offset, [`world::SCENE_SPACING_M`] apart), ego
//! (origin on the ground under the rear axle, x forward, z up) and LiDAR (x forward, y left, z up,
//! origin at the sensor; [`lidar_to_ego`] is a fixed translation). Output is deterministic: the same
//! config and seed give bit-identical scenes, for any number of threads.
//!
//! Files: `primitives` (shapes, ray intersection, surface samples), `bvh`, `road` (street geometry),
//! `ground` (height field and its ray march), `objects` (object shapes and sizes), `motion`, `world`
//! (layout and static stuff), `traffic` (objects and how they move), `lidar` (sensor and return model),
//! `scene` (the timeline and per-frame annotations), `truth` (unoccluded surface samples, visibility),
//! `raster` (drivable-area map).
pub mod bvh;
pub mod ground;
pub mod labels;
pub mod lidar;
pub mod motion;
pub mod objects;
pub mod primitives;
pub mod raster;
pub mod road;
pub mod scene;
pub mod traffic;
pub mod truth;
pub mod world;

#[cfg(test)]
mod tests;

use crate::error::{Error, Result};
use crate::geom::boxes::Box3d;
use crate::geom::transform::{Pose, Quat};
use serde::{Deserialize, Serialize};

pub use raster::{drivable_raster, try_drivable_raster};
pub use scene::{simulate_scene, simulate_scene_with_sensor};
pub use truth::{truth_surface, try_truth_surface};

/// How much of the scene hides the objects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Occlusion {
    /// Ordinary streets.
    Normal,
    /// Denser parked rows, more walls, hedges, poles and trees between the road and the objects, and
    /// pedestrians in groups.
    Heavy,
}

/// Configuration of the synthetic world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SynthConfig {
    /// Seed of everything; scene `i` draws from streams derived from `(seed, i)`.
    pub seed: u64,
    /// Number of scenes.
    pub scenes: usize,
    /// Scene length in seconds, 0.5..=120 (rounded to whole 0.5 s keyframe periods).
    pub scene_seconds: f64,
    /// Non-key sweeps between consecutive keyframes (2 Hz): 9 gives nuScenes' 20 Hz sweep cadence.
    pub sweeps_per_keyframe: usize,
    /// LiDAR beams: 32 (HDL-32E) or 16 (every other beam).
    pub beams: usize,
    /// Probability that a beam is dead for a whole scene.
    pub beam_drop: f64,
    /// Occlusion level of the layouts.
    pub occlusion: Occlusion,
    /// World version: 2 (the default for new worlds) adds what real labels have ([`labels`]:
    /// flat.other forecourts, noise returns, void points in box overlaps); 1 is the world before it,
    /// kept bit for bit. A `synth.json` without the key is version 1.
    #[serde(default = "world_version_1")]
    pub world_version: u32,
}

fn world_version_1() -> u32 {
    1
}

/// The newest world version.
pub const WORLD_VERSION: u32 = 2;

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 0,
            scenes: 10,
            scene_seconds: 6.0,
            sweeps_per_keyframe: 2,
            beams: 32,
            beam_drop: 0.0,
            occlusion: Occlusion::Normal,
            world_version: WORLD_VERSION,
        }
    }
}

impl SynthConfig {
    /// Check ranges; errors name the key.
    pub fn validate(&self) -> Result<()> {
        if self.scenes == 0 || self.scenes > 100_000 {
            return Err(Error::config("scenes", format!("{} is not in 1..=100000", self.scenes)));
        }
        // Up to 2 minutes: the ego then drives at most ~1.5 km, so the scene worlds (2 km apart) never
        // overlap.
        if !self.scene_seconds.is_finite() || self.scene_seconds < 0.5 || self.scene_seconds > 120.0 {
            return Err(Error::config("scene_seconds", format!("{} is not in [0.5, 120] seconds", self.scene_seconds)));
        }
        if self.sweeps_per_keyframe > 49 {
            return Err(Error::config(
                "sweeps_per_keyframe",
                format!("{} is more than 49 (sweeps would be closer than 10 ms)", self.sweeps_per_keyframe),
            ));
        }
        if !(1..=WORLD_VERSION).contains(&self.world_version) {
            return Err(Error::config("world_version", format!("{} is not a world version (1 to {WORLD_VERSION})", self.world_version)));
        }
        if self.beams != 32 && self.beams != 16 {
            return Err(Error::config("beams", format!("{} is not 32 or 16", self.beams)));
        }
        if !(self.beam_drop.is_finite() && (0.0..1.0).contains(&self.beam_drop)) {
            return Err(Error::config("beam_drop", format!("{} is not a probability in [0, 1)", self.beam_drop)));
        }
        Ok(())
    }
}

/// One LiDAR return.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimPoint {
    /// Position in the sensor frame at the sweep time, m.
    pub xyz: [f32; 3],
    /// Intensity 0..255 (integer-valued).
    pub intensity: f32,
    /// Laser ring (0 = lowest beam of the sensor).
    pub ring: u8,
    /// lidarseg category index (`classes::category_index`).
    pub category: u8,
    /// 0 = no object, else object index + 1.
    pub instance: u32,
    /// Azimuth step of the ray within the revolution (HDL-32E: firing order from the sweep's random
    /// phase; TOP laser: the range image column).
    pub column: u16,
    /// Range from the sensor origin, m (`|xyz|` before rounding to f32).
    pub range: f32,
    /// Pulse elongation (TOP laser; 0 for the HDL-32E).
    pub elongation: f32,
}

/// An object's annotation in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectState {
    /// Index into [`SynthScene::objects`].
    pub object: u32,
    /// Box in the GLOBAL frame; `velocity` = global (vx, vy), m/s.
    pub bbox: Box3d,
    /// nuScenes attribute name, "" if none.
    pub attribute: &'static str,
    /// Ray hits on this object in this frame (= points with `instance == object + 1`).
    pub num_lidar_pts: u32,
    /// Fraction of the object's outward surface samples that the sensor sees, 0..1: samples hidden
    /// by the object itself (its far side) are not counted, so an unoccluded object scores 1.
    pub visibility: f32,
}

/// One sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrame {
    pub timestamp_us: i64,
    pub is_keyframe: bool,
    /// Ego → global.
    pub ego_pose: Pose,
    pub points: Vec<SimPoint>,
    /// Every object within 80 m of the ego (box centre, horizontal distance) at this time.
    pub objects: Vec<ObjectState>,
}

/// A scene's object (instance).
#[derive(Debug, Clone, PartialEq)]
pub struct SynthObject {
    /// Official nuScenes category name.
    pub category: &'static str,
    /// [l, w, h], m.
    pub size: [f64; 3],
}

/// A simulated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthScene {
    pub name: String,
    pub index: usize,
    pub objects: Vec<SynthObject>,
    /// In time order; the first frame is a keyframe.
    pub frames: Vec<SynthFrame>,
}

/// Height of the sensor above the ground, m.
pub const LIDAR_HEIGHT_M: f64 = 1.84;

/// The fixed LiDAR → ego calibration: translation [0.943, 0.0, 1.84] m, identity rotation.
pub fn lidar_to_ego() -> Pose {
    Pose::new(Quat::IDENTITY, [0.943, 0.0, LIDAR_HEIGHT_M])
}

/// Map raster of the drivable area.
#[derive(Debug, Clone, PartialEq)]
pub struct MapRaster {
    pub width: u32,
    pub height: u32,
    /// Metres per pixel.
    pub resolution_m: f64,
    /// Global xy of the bottom-left corner of pixel (0, height-1) (the map's bottom-left corner).
    pub origin_xy: [f64; 2],
    /// Row-major, row 0 = top (largest y); 255 drivable, else 0.
    pub drivable: Vec<u8>,
}

impl crate::config::Validate for SynthConfig {
    fn validate(&self) -> Result<()> {
        SynthConfig::validate(self)
    }
}
