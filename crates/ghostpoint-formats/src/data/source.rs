//! The interface every dataset view implements (nuScenes tree, Waymo segment folder, MCAP folder, ...):
//! random access to scans by index, so that the streaming loader can shuffle, prefetch and split.
use crate::data::scan::Scan;
use crate::error::Result;

pub trait ScanSource: Send + Sync {
    /// Human-readable description (`nuscenes v1.0-mini mini_train @ /data/nus`).
    fn describe(&self) -> String;
    /// Number of scans.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Stable identifier of scan `i` (sample token, `context:timestamp`, `file#message`).
    fn id(&self, i: usize) -> String;
    /// The file scan `i` is read from, where the id does not already say it (a nuScenes keyframe's
    /// `.pcd.bin`): errors about the scan name it.
    fn file(&self, _i: usize) -> Option<String> {
        None
    }
    /// Load scan `i` (points in its LiDAR/vehicle frame, features `[x, y, z, intensity/255, Δt]`).
    fn load(&self, i: usize) -> Result<Scan>;
}
