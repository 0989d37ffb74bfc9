//! Small shared helpers: deterministic randomness, atomic file output, progress bars, run directories, SIGINT / SIGTERM for training runs, process CPU and memory readings.
pub mod device;
pub mod fsx;
pub mod npz;
pub mod procstat;
pub mod progress;
pub mod rng;
pub mod rundir;
pub mod signal;
