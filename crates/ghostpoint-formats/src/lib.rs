//! ghostpoint-formats: the dataset readers (nuScenes tables and `.pcd.bin`, Waymo v1 segments and
//! `Objects` files, MCAP logs), the scan type every source yields, the streaming loader and the
//! augmentations. No libtorch: `cargo test -p ghostpoint-formats` runs without the wheel.
pub(crate) use ghostpoint_core::{config, error, geom, util};

pub mod data;
#[doc(hidden)]
pub mod testing;

pub use ghostpoint_core::{Error, Result};
