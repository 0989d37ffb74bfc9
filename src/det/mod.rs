//! Detection beyond the network: CenterPoint's task groups, Gaussian heatmap targets, and (with the
//! evaluators) decoding and result export.
pub mod targets;
