//! Point Transformer V3: config presets, typed input batch, grid levels, blocks, pooling, the model,
//! the Pointcept checkpoint name mapping and the parameter table.
pub mod batch;
pub mod block;
pub mod config;
pub mod export;
pub mod flops;
pub mod level;
pub mod model;
pub mod params;
pub mod pooling;
pub mod procedural_scan;
#[cfg(test)]
mod tests;
pub mod timing;

pub use batch::PointBatch;
pub use config::{Ptv3Config, Ptv3Mode, UnpoolCpeInput};
pub use model::{LevelOutput, Ptv3, Ptv3Output, Upcast};
pub use params::ParamTable;
