//! Helpers of the training side: devices and run directories here; the rest (atomic files, npz, RNG,
//! progress, signals, process readings) from ghostpoint-core, re-exported.
pub use ghostpoint_core::util::*;
pub mod device;
pub mod rundir;
