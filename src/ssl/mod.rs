//! The self-supervised objectives and their machinery: block masking, Zipf-Sinkhorn Softmaps (DOS),
//! PIT-normalised centre offsets and spatial clustering (PointINS), instance voxel dilation and
//! neighbourhood sampling, k-NN token initialisation (GhostPoint), losses and schedules.
pub mod cnn;
pub mod config;
pub mod distill;
pub mod distributions;
pub mod ground;
pub mod heads;
pub mod instances;
pub mod losses;
pub mod masking;
pub mod model;
pub mod neighbourhood;
pub mod objective;
pub mod pit;
pub mod schedules;
pub mod softmap;
pub mod views;
