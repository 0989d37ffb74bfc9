//! Rows of the nuScenes v1.0 tables, with the devkit's field names and JSON types, so that a tree we
//! write loads in the official devkit and a real tree loads here. Empty link fields are `""`.
use serde::{Deserialize, Serialize};

pub type Token = String;

/// The table names, in the order the devkit loads them. All 13 must exist in `<dataroot>/<version>/`.
pub const TABLES: [&str; 13] = [
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attribute {
    pub token: Token,
    pub name: String,
    pub description: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibratedSensor {
    pub token: Token,
    pub sensor_token: Token,
    pub translation: [f64; 3],
    /// Quaternion w, x, y, z.
    pub rotation: [f64; 4],
    /// 3×3 for cameras, `[]` for LiDAR and radar.
    pub camera_intrinsic: Vec<Vec<f64>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Category {
    pub token: Token,
    pub name: String,
    pub description: String,
    /// lidarseg label index (present in v1.0 trees with lidarseg).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<u32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EgoPose {
    pub token: Token,
    pub timestamp: i64,
    pub rotation: [f64; 4],
    pub translation: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    pub token: Token,
    pub category_token: Token,
    pub nbr_annotations: u32,
    pub first_annotation_token: Token,
    pub last_annotation_token: Token,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Log {
    pub token: Token,
    pub logfile: String,
    pub vehicle: String,
    pub date_captured: String,
    pub location: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Map {
    pub token: Token,
    pub log_tokens: Vec<Token>,
    pub category: String,
    /// Mask PNG relative to the dataroot (`maps/<token>.png`).
    pub filename: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub token: Token,
    pub timestamp: i64,
    pub prev: Token,
    pub next: Token,
    pub scene_token: Token,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleAnnotation {
    pub token: Token,
    pub sample_token: Token,
    pub instance_token: Token,
    pub visibility_token: Token,
    pub attribute_tokens: Vec<Token>,
    /// Box centre, global frame.
    pub translation: [f64; 3],
    /// Width, length, height.
    pub size: [f64; 3],
    pub rotation: [f64; 4],
    pub prev: Token,
    pub next: Token,
    pub num_lidar_pts: i64,
    pub num_radar_pts: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleData {
    pub token: Token,
    pub sample_token: Token,
    pub ego_pose_token: Token,
    pub calibrated_sensor_token: Token,
    pub timestamp: i64,
    pub fileformat: String,
    pub is_key_frame: bool,
    pub height: u32,
    pub width: u32,
    /// Relative to the dataroot (`samples/LIDAR_TOP/...pcd.bin` or `sweeps/LIDAR_TOP/...`).
    pub filename: String,
    pub prev: Token,
    pub next: Token,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub token: Token,
    pub log_token: Token,
    pub nbr_samples: u32,
    pub first_sample_token: Token,
    pub last_sample_token: Token,
    pub name: String,
    pub description: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sensor {
    pub token: Token,
    pub channel: String,
    pub modality: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Visibility {
    pub description: String,
    pub token: Token,
    pub level: String,
}

/// A row of `lidarseg.json` / `panoptic.json`: a label file per keyframe LiDAR sample_data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelFile {
    pub token: Token,
    pub sample_data_token: Token,
    /// Relative to the dataroot (`lidarseg/<version>/<token>_lidarseg.bin`).
    pub filename: String,
}

/// `splits.json` written by `ghostpoint synth` for versions other than v1.0-mini: split name → scene names.
pub type Splits = std::collections::BTreeMap<String, Vec<String>>;

/// The official v1.0-mini scene split.
pub const MINI_TRAIN: [&str; 8] =
    ["scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077", "scene-1094", "scene-1100"];
pub const MINI_VAL: [&str; 2] = ["scene-0103", "scene-0916"];
