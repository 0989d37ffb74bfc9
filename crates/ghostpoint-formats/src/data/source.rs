//! The interface every dataset view implements (nuScenes tree, Waymo segment folder, MCAP folder, ...):
//! random access to scans by index, so that the streaming loader can shuffle, prefetch and split.
use crate::data::loader::OnBadScan;
use crate::data::mcap::dataset::{McapDataset, McapOptions};
use crate::data::nuscenes::source::{NuScenesSource, NuScenesView};
use crate::data::scan::Scan;
use crate::data::waymo::dataset::{WaymoDataset, WaymoOptions};
use crate::error::{Error, IoContext, Result};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;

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

/// The dataset files under `root`: `root` itself when it is a file, else its `*.ext` entries in name
/// order; an error saying `none` (naming `root`) when there are none.
pub fn files_with_extension(root: &std::path::Path, ext: &str, none: &str) -> Result<Vec<PathBuf>> {
    if root.is_file() {
        return Ok(vec![root.to_path_buf()]);
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(root)
        .at(root)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(Error::data(root, none));
    }
    Ok(v)
}

/// Where the unlabeled scans come from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum DataSource {
    Nuscenes(NuScenesView),
    /// A folder of Waymo v1 segments; `every: 5` is the paper's 20 % pretraining subset.
    Waymo {
        root: PathBuf,
        sweeps: usize,
        every: usize,
    },
    /// A folder of .mcap files (or one file); `topic` None takes the only point-cloud topic.
    Mcap {
        root: PathBuf,
        topic: Option<String>,
        sweeps: usize,
    },
}

impl DataSource {
    /// Open the source; `on_bad_scan` decides whether a cut-off Waymo segment or MCAP file fails the
    /// open (`error`) or keeps its readable part and lists the rest as a skipped scan (`skip`).
    pub fn open(&self, on_bad_scan: OnBadScan) -> Result<Arc<dyn ScanSource>> {
        Ok(match self {
            DataSource::Nuscenes(v) => Arc::new(NuScenesSource::open(v.clone())?),
            DataSource::Waymo { root, sweeps, every } => Arc::new(WaymoDataset::open(
                root,
                WaymoOptions { sweeps: *sweeps, every: *every, on_bad_scan, ..Default::default() },
            )?),
            DataSource::Mcap { root, topic, sweeps } => {
                Arc::new(McapDataset::open(root, McapOptions { topic: topic.clone(), sweeps: *sweeps, on_bad_scan })?)
            }
        })
    }
}
