//! nuScenes: the 13 JSON tables of a dataroot (`schema`), their loading with link checks (`db`), and the
//! scan view (`source`) that merges a keyframe with its sweeps and turns annotations into LiDAR-frame
//! boxes. Works on the real dataset and on the tree `ghostpoint synth` writes.
pub mod db;
pub mod schema;
pub mod source;
pub mod sweeps;
