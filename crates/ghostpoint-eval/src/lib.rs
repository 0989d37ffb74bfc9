//! ghostpoint-eval: the nuScenes detection metric (mAP, NDS, TP errors; the devkit's files) and the
//! Waymo 3D AP / APH (LEVEL_1 / LEVEL_2), each checked against the official tool. No libtorch.
pub(crate) use ghostpoint_core::{error, geom, util};
pub(crate) use ghostpoint_formats::data;

pub mod eval;

pub use ghostpoint_core::{Error, Result};
