//! The one in-memory scan type every source produces.
use crate::data::classes::{DetClass, WaymoType};
use crate::geom::boxes::Box3d;
use crate::geom::transform::Pose;
use serde::{Deserialize, Serialize};

/// Number of point features: `[x, y, z, intensity/255, Δt]`.
pub const POINT_FEATS: usize = 5;
pub type Point = [f32; POINT_FEATS];

/// A scan in the LiDAR frame of its keyframe.
#[derive(Debug, Clone, Default)]
pub struct Scan {
    /// Identifier: nuScenes sample token, Waymo `context_name:timestamp`, MCAP `topic@log_time`.
    pub id: String,
    /// Scene / segment / file it came from.
    pub scene: String,
    /// Keyframe timestamp in microseconds.
    pub timestamp_us: i64,
    /// Points `[x, y, z, intensity/255, Δt]` (Δt in seconds before the keyframe, 0 for the keyframe).
    pub points: Vec<Point>,
    /// Laser ring of each point, when known.
    pub ring: Option<Vec<u8>>,
    /// Per-point lidarseg category index (keyframe points only; sweep points carry 0 = noise/ignore).
    pub semantic: Option<Vec<u8>>,
    /// Per-point panoptic label `category * 1000 + instance`.
    pub panoptic: Option<Vec<u16>>,
    /// Ground-truth boxes in the LiDAR frame.
    pub boxes: Vec<Annotation>,
    /// LiDAR → global pose at the keyframe (for exporting results in the global frame).
    pub lidar_to_global: Pose,
    /// LiDAR → ego pose (calibration).
    pub lidar_to_ego: Pose,
}

/// Which label vocabulary a box carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum BoxLabel {
    NuScenes(DetClass),
    Waymo(WaymoType),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Annotation {
    /// Box in the scan's LiDAR frame; `velocity` in that frame (NaN when unknown).
    pub bbox: Box3d,
    /// Detection label (None for categories outside the detection vocabulary).
    pub label: Option<BoxLabel>,
    /// Source category name (`vehicle.car`, `TYPE_VEHICLE`, ...).
    pub category: String,
    /// Instance identity across frames (nuScenes instance token, Waymo label id).
    pub instance: String,
    /// LiDAR points in the box as recorded by the dataset (-1 when unknown).
    pub num_lidar_pts: i64,
    /// nuScenes attribute name ("" when none).
    pub attribute: String,
    /// Waymo difficulty level (0 = unknown) or nuScenes visibility level (1-4).
    pub difficulty: i32,
}

impl Scan {
    pub fn xyz(&self) -> impl Iterator<Item = [f64; 3]> + '_ {
        self.points.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
    }
}
