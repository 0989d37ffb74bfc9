//! Official detection metrics, reimplemented in Rust with the reference implementations' semantics:
//! [`nuscenes`] (the nuscenes-devkit's mAP / TP errors / NDS) and [`waymo`] (Waymo Open Dataset 3-D
//! detection AP / APH by difficulty level, object type and range). [`numpy`] and [`pyjson`] hold the
//! NumPy and Python-`json` behaviour the nuScenes numbers and files depend on.
pub mod numpy;
pub mod nuscenes;
pub mod pyjson;
pub mod waymo;
