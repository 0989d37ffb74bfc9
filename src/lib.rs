//! ghostpoint: self-supervised pretraining of LiDAR backbones by hallucinating occluded structure
//! (the GhostPoint method: DOS Softmaps + PointINS centre offsets + a neighbourhood predictor), and its
//! transfer to CenterPoint 3D detection. The crate mirrors the data flow, one folder a stage:
//! `data` → `geom` → `nn` → `ssl` → `tasks` → `eval` → `viz`. See docs/ARCHITECTURE.md.
pub mod cli;
pub mod config;
pub mod data;
pub mod det;
pub mod error;
pub mod eval;
pub mod geom;
pub mod nn;
pub mod ssl;
pub mod tasks;
#[doc(hidden)]
pub mod testing;
pub mod train;
pub mod util;
pub mod viz;

pub use error::{Error, Result};
