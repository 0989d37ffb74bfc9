//! Hand-written prost messages for the parts of the Waymo Open Dataset v1 protos that ghostpoint reads
//! (`dataset.proto`, `label.proto`, `protos/metrics.proto`, proto2 syntax, package `waymo.open_dataset`).
//!
//! Field numbers and wire types are those of the official `.proto` files. Scalars are proto2
//! `optional` (presence kept as `Option`), so that a decoded message re-encodes to the same bytes. Enums
//! are carried as `i32` (same varint wire format). `repeated double` fields in proto2 are not packed, so
//! they are declared `packed = "false"` (decoding accepts both forms anyway); `MatrixFloat.data` is
//! declared `[packed = true]` upstream. Fields not listed here (camera images, camera labels, maps, ...)
//! are skipped by the decoder.
use prost::Message;

// ---- dataset.proto ---------------------------------------------------------------------------------

#[derive(Clone, PartialEq, Message)]
pub struct MatrixShape {
    #[prost(int32, repeated, packed = "false", tag = "1")]
    pub dims: Vec<i32>,
}

/// `MatrixFloat`: a row-major tensor; range images are `[H, W, 4]`, top-laser pixel poses `[H, W, 6]`.
#[derive(Clone, PartialEq, Message)]
pub struct MatrixFloat {
    #[prost(float, repeated, packed = "true", tag = "1")]
    pub data: Vec<f32>,
    #[prost(message, optional, tag = "2")]
    pub shape: Option<MatrixShape>,
}

/// Row-major 4×4 matrix (16 doubles).
#[derive(Clone, PartialEq, Message)]
pub struct Transform {
    #[prost(double, repeated, packed = "false", tag = "1")]
    pub transform: Vec<f64>,
}

#[derive(Clone, PartialEq, Message)]
pub struct LaserCalibration {
    /// `LaserName.Name`: 1 TOP, 2 FRONT, 3 SIDE_LEFT, 4 SIDE_RIGHT, 5 REAR.
    #[prost(int32, optional, tag = "1")]
    pub name: Option<i32>,
    /// Explicit per-row inclinations (radians), ascending; empty for uniformly spaced beams.
    #[prost(double, repeated, packed = "false", tag = "2")]
    pub beam_inclinations: Vec<f64>,
    #[prost(double, optional, tag = "3")]
    pub beam_inclination_min: Option<f64>,
    #[prost(double, optional, tag = "4")]
    pub beam_inclination_max: Option<f64>,
    /// Sensor → vehicle.
    #[prost(message, optional, tag = "5")]
    pub extrinsic: Option<Transform>,
}

#[derive(Clone, PartialEq, Message)]
pub struct ObjectCount {
    #[prost(int32, optional, tag = "1")]
    pub r#type: Option<i32>,
    #[prost(int32, optional, tag = "2")]
    pub count: Option<i32>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Stats {
    #[prost(message, repeated, tag = "1")]
    pub laser_object_counts: Vec<ObjectCount>,
    #[prost(string, optional, tag = "2")]
    pub time_of_day: Option<String>,
    #[prost(string, optional, tag = "3")]
    pub location: Option<String>,
    #[prost(string, optional, tag = "4")]
    pub weather: Option<String>,
    #[prost(message, repeated, tag = "5")]
    pub camera_object_counts: Vec<ObjectCount>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Context {
    #[prost(string, optional, tag = "1")]
    pub name: Option<String>,
    #[prost(message, repeated, tag = "3")]
    pub laser_calibrations: Vec<LaserCalibration>,
    #[prost(message, optional, tag = "4")]
    pub stats: Option<Stats>,
}

/// `RangeImage`: zlib-compressed serialized `MatrixFloat`s.
#[derive(Clone, PartialEq, Message)]
pub struct RangeImage {
    /// Deprecated uncompressed form.
    #[prost(message, optional, tag = "1")]
    pub range_image: Option<MatrixFloat>,
    /// `[H, W, 4]`: range, intensity, elongation, is_in_nlz.
    #[prost(bytes = "vec", optional, tag = "2")]
    pub range_image_compressed: Option<Vec<u8>>,
    #[prost(bytes = "vec", optional, tag = "3")]
    pub camera_projection_compressed: Option<Vec<u8>>,
    /// TOP laser, first return only: `[H, W, 6]` per-pixel vehicle pose (roll, pitch, yaw, x, y, z).
    #[prost(bytes = "vec", optional, tag = "4")]
    pub range_image_pose_compressed: Option<Vec<u8>>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Laser {
    #[prost(int32, optional, tag = "1")]
    pub name: Option<i32>,
    #[prost(message, optional, tag = "2")]
    pub ri_return1: Option<RangeImage>,
    #[prost(message, optional, tag = "3")]
    pub ri_return2: Option<RangeImage>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Frame {
    #[prost(message, optional, tag = "1")]
    pub context: Option<Context>,
    #[prost(int64, optional, tag = "2")]
    pub timestamp_micros: Option<i64>,
    /// Vehicle → global.
    #[prost(message, optional, tag = "3")]
    pub pose: Option<Transform>,
    #[prost(message, repeated, tag = "5")]
    pub lasers: Vec<Laser>,
    #[prost(message, repeated, tag = "6")]
    pub laser_labels: Vec<Label>,
}

// ---- label.proto -----------------------------------------------------------------------------------

/// `Label.Box` (note: width is field 4, length field 5).
#[derive(Clone, PartialEq, Message)]
pub struct LabelBox {
    #[prost(double, optional, tag = "1")]
    pub center_x: Option<f64>,
    #[prost(double, optional, tag = "2")]
    pub center_y: Option<f64>,
    #[prost(double, optional, tag = "3")]
    pub center_z: Option<f64>,
    #[prost(double, optional, tag = "4")]
    pub width: Option<f64>,
    #[prost(double, optional, tag = "5")]
    pub length: Option<f64>,
    #[prost(double, optional, tag = "6")]
    pub height: Option<f64>,
    #[prost(double, optional, tag = "7")]
    pub heading: Option<f64>,
}

#[derive(Clone, PartialEq, Message)]
pub struct LabelMetadata {
    #[prost(double, optional, tag = "1")]
    pub speed_x: Option<f64>,
    #[prost(double, optional, tag = "2")]
    pub speed_y: Option<f64>,
    #[prost(double, optional, tag = "3")]
    pub accel_x: Option<f64>,
    #[prost(double, optional, tag = "4")]
    pub accel_y: Option<f64>,
    #[prost(double, optional, tag = "5")]
    pub speed_z: Option<f64>,
    #[prost(double, optional, tag = "6")]
    pub accel_z: Option<f64>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Association {
    #[prost(string, optional, tag = "1")]
    pub laser_object_id: Option<String>,
}

/// `Label` without the keypoint oneof (fields 8, 9), which is skipped.
#[derive(Clone, PartialEq, Message)]
pub struct Label {
    #[prost(message, optional, tag = "1")]
    pub r#box: Option<LabelBox>,
    #[prost(message, optional, tag = "2")]
    pub metadata: Option<LabelMetadata>,
    /// `Label.Type`: 0 UNKNOWN, 1 VEHICLE, 2 PEDESTRIAN, 3 SIGN, 4 CYCLIST.
    #[prost(int32, optional, tag = "3")]
    pub r#type: Option<i32>,
    #[prost(string, optional, tag = "4")]
    pub id: Option<String>,
    /// 0 UNKNOWN, 1 LEVEL_1, 2 LEVEL_2.
    #[prost(int32, optional, tag = "5")]
    pub detection_difficulty_level: Option<i32>,
    #[prost(int32, optional, tag = "6")]
    pub tracking_difficulty_level: Option<i32>,
    #[prost(int32, optional, tag = "7")]
    pub num_lidar_points_in_box: Option<i32>,
    #[prost(message, optional, tag = "10")]
    pub association: Option<Association>,
    #[prost(string, optional, tag = "11")]
    pub most_visible_camera_name: Option<String>,
    #[prost(message, optional, tag = "12")]
    pub camera_synced_box: Option<LabelBox>,
    #[prost(int32, optional, tag = "13")]
    pub num_top_lidar_points_in_box: Option<i32>,
}

// ---- protos/metrics.proto --------------------------------------------------------------------------

/// `Object`: one detection (or ground-truth box) of one frame; the submission unit.
#[derive(Clone, PartialEq, Message)]
pub struct Object {
    #[prost(message, optional, tag = "1")]
    pub object: Option<Label>,
    #[prost(float, optional, tag = "2", default = "1.0")]
    pub score: Option<f32>,
    #[prost(bool, optional, tag = "3")]
    pub overlap_with_nlz: Option<bool>,
    #[prost(string, optional, tag = "4")]
    pub context_name: Option<String>,
    #[prost(int64, optional, tag = "5")]
    pub frame_timestamp_micros: Option<i64>,
    /// `CameraName.Name`, for camera-only detections.
    #[prost(int32, optional, tag = "6")]
    pub camera_name: Option<i32>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Polygon2d {
    #[prost(double, repeated, packed = "false", tag = "1")]
    pub x: Vec<f64>,
    #[prost(double, repeated, packed = "false", tag = "2")]
    pub y: Vec<f64>,
    #[prost(string, optional, tag = "3")]
    pub id: Option<String>,
}

#[derive(Clone, PartialEq, Message)]
pub struct NoLabelZoneObject {
    #[prost(message, optional, tag = "1")]
    pub zone: Option<Polygon2d>,
    #[prost(string, optional, tag = "2")]
    pub context_name: Option<String>,
    #[prost(int64, optional, tag = "3")]
    pub frame_timestamp_micros: Option<i64>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Objects {
    #[prost(message, repeated, tag = "1")]
    pub objects: Vec<Object>,
    #[prost(message, repeated, tag = "2")]
    pub no_label_zone_objects: Vec<NoLabelZoneObject>,
}

/// Laser names in `LaserName.Name` order.
pub fn laser_name(v: i32) -> &'static str {
    match v {
        1 => "TOP",
        2 => "FRONT",
        3 => "SIDE_LEFT",
        4 => "SIDE_RIGHT",
        5 => "REAR",
        _ => "UNKNOWN",
    }
}

/// `LaserName.TOP`.
pub const LASER_TOP: i32 = 1;

/// Decode a message from untrusted bytes, naming the file and what it was.
pub fn decode<M: Message + Default>(bytes: &[u8], path: &std::path::Path, what: &str) -> crate::Result<M> {
    M::decode(bytes).map_err(|e| crate::Error::data(path, format!("{what}: invalid protobuf: {e}")))
}
