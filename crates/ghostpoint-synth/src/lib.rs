//! ghostpoint-synth: the synthetic occlusion world (scenes of ground, buildings and moving objects
//! scanned by a simulated LiDAR, with the complete object surfaces as truth) and its writers: a
//! nuScenes tree (`nuscenes_tree`) and Waymo v1 segments (`waymo_tree`). No libtorch.
pub(crate) use ghostpoint_core::{config, error, geom, util};
pub(crate) use ghostpoint_formats::data;

pub mod nuscenes_tree;
pub mod synth;
pub mod waymo_tree;

pub use waymo_tree::{write_waymo_tree, WaymoTreeSpec, WaymoTreeSummary};

pub use ghostpoint_core::{Error, Result};
