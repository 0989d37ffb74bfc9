//! Data: file formats (nuScenes, Waymo, MCAP, `.pcd.bin`), the synthetic world, the streaming loader
//! and the augmentations. Every source yields [`scan::Scan`]s in the keyframe's LiDAR frame with point
//! features `[x, y, z, intensity/255, Δt]`.
pub mod classes;
pub mod mcap;
pub mod scan;
pub mod source;
pub mod waymo;
