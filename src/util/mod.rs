//! Small shared helpers: deterministic randomness, atomic file output, progress bars, run directories, SIGINT / SIGTERM for training runs.
pub mod device;
pub mod fsx;
pub mod npz;
pub mod progress;
pub mod rng;
pub mod rundir;
pub mod signal;
