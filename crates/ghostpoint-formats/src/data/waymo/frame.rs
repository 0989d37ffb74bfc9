//! One Waymo v1 `Frame` decoded into plain Rust: context (name, stats, laser calibrations), vehicle pose,
//! laser labels and the points of all lasers and both returns, and its conversion to a [`Scan`].
//!
//! Facts reproduced:
//! * `Frame.pose` and `LaserCalibration.extrinsic` are row-major 4×4 (`Transform.transform`, 16 doubles);
//!   the pose maps vehicle → global, the extrinsic sensor → vehicle.
//! * Laser labels are boxes in the vehicle frame: centre, `length` along the heading, `width`, `height`,
//!   `heading` about +z; `metadata.speed_{x,y}` is the velocity in the vehicle frame.
//! * Lasers are decoded in `LaserName` order (as `frame_utils` sorts calibrations by name), first return
//!   then second; the TOP laser's pixel poses come from its first return.
//! * Waymo intensity is not 0–255: a [`Scan`] feature gets `tanh(intensity)` (in [0, 1)), the squashing
//!   CenterPoint's Waymo pipeline uses. Raw intensity and elongation stay in [`WaymoFrame::points`].
use crate::data::classes::WaymoType;
use crate::data::scan::{Annotation, BoxLabel, Point, Scan};
use crate::data::waymo::proto::{self, Transform};
use crate::data::waymo::range_image::{self, LaserGeometry, LidarPoint, Mat4, Matrix, PixelPoses};
use crate::error::{Error, Result};
use crate::geom::boxes::Box3d;
use crate::geom::transform::Pose;
use std::path::Path;

/// Which Waymo label types become detection labels; the rest keep `label: None`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct WaymoClasses {
    /// Keep `TYPE_SIGN` (the official 3D detection benchmark uses only Vehicle / Pedestrian / Cyclist).
    pub keep_sign: bool,
}

impl WaymoClasses {
    pub fn label(&self, t: WaymoType) -> Option<BoxLabel> {
        match t {
            WaymoType::Vehicle | WaymoType::Pedestrian | WaymoType::Cyclist => Some(BoxLabel::Waymo(t)),
            WaymoType::Sign if self.keep_sign => Some(BoxLabel::Waymo(t)),
            _ => None,
        }
    }
}

/// Spelling of a `Label.Type` value, also for values outside the enum.
pub fn type_name(v: i32) -> String {
    WaymoType::from_i32(v).map(|t| t.proto_name().to_string()).unwrap_or_else(|| format!("TYPE_{v}"))
}

#[derive(Debug, Clone, PartialEq)]
pub struct LaserInfo {
    /// `LaserName.Name`.
    pub name: i32,
    pub beam_inclinations: Vec<f64>,
    pub beam_inclination_min: f64,
    pub beam_inclination_max: f64,
    /// Sensor → vehicle (identity when absent).
    pub extrinsic: Mat4,
    /// Whether the calibration carried an extrinsic.
    pub has_extrinsic: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct WaymoLabel {
    /// Box in the vehicle frame; velocity from `metadata.speed_{x,y}` (NaN when absent).
    pub bbox: Box3d,
    /// `Label.Type` as stored.
    pub type_id: i32,
    pub id: String,
    pub detection_difficulty: i32,
    pub tracking_difficulty: i32,
    /// -1 when absent.
    pub num_lidar_points: i64,
    pub num_top_lidar_points: i64,
    pub speed: [f64; 3],
    pub accel: [f64; 3],
}

#[derive(Debug, Clone, Default)]
pub struct WaymoFrame {
    pub context_name: String,
    pub timestamp_micros: i64,
    pub location: String,
    pub time_of_day: String,
    pub weather: String,
    /// Vehicle → global (row-major 4×4).
    pub pose: Mat4,
    pub lasers: Vec<LaserInfo>,
    pub labels: Vec<WaymoLabel>,
    /// All returns of all lasers in the vehicle frame (empty when the frame has no range images).
    pub points: Vec<LidarPoint>,
    /// Number of range images decoded.
    pub range_images: usize,
}

const IDENTITY: Mat4 = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

fn mat4(t: &Transform, path: &Path, what: &str) -> Result<Mat4> {
    if t.transform.len() != 16 {
        return Err(Error::data(path, format!("{what}: transform has {} values, 16 expected", t.transform.len())));
    }
    let mut m = [[0.0; 4]; 4];
    for (i, v) in t.transform.iter().enumerate() {
        m[i / 4][i % 4] = *v;
    }
    check_rigid(&m).map_err(|msg| Error::data(path, format!("{what}: {msg}")))?;
    Ok(m)
}

/// A pose / extrinsic must be rigid: finite, rotation block orthonormal with determinant +1 (to 1e-3),
/// bottom row (0, 0, 0, 1), translation within ±1e7 m.
pub fn check_rigid(m: &Mat4) -> std::result::Result<(), String> {
    if !m.iter().flatten().all(|v| v.is_finite()) {
        return Err("transform has non-finite values".into());
    }
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("bottom row {:?} is not (0, 0, 0, 1)", m[3]));
    }
    for a in 0..3 {
        for b in 0..3 {
            let dot: f64 = (0..3).map(|k| m[k][a] * m[k][b]).sum();
            let want = if a == b { 1.0 } else { 0.0 };
            if (dot - want).abs() > 1e-3 {
                return Err(format!("rotation block is not orthonormal (columns {a}·{b} = {dot})"));
            }
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if (det - 1.0).abs() > 1e-3 {
        return Err(format!("rotation block has determinant {det}, not +1"));
    }
    if !(0..3).all(|r| m[r][3].abs() <= 1e7) {
        return Err(format!("translation ({}, {}, {}) is beyond ±1e7 m", m[0][3], m[1][3], m[2][3]));
    }
    Ok(())
}

/// Decode only the framing-level proto (no range image decompression).
pub fn parse_frame_proto(payload: &[u8], path: &Path, offset: u64) -> Result<proto::Frame> {
    proto::decode(payload, path, &format!("Frame in record at byte {offset}"))
}

impl WaymoFrame {
    /// Decode a serialized `Frame` (the record at byte `offset` of `path`); `with_points` also
    /// decompresses and converts the range images.
    pub fn decode(payload: &[u8], path: &Path, offset: u64, with_points: bool) -> Result<WaymoFrame> {
        let f = parse_frame_proto(payload, path, offset)?;
        WaymoFrame::from_proto(&f, path, offset, with_points)
    }

    pub fn from_proto(f: &proto::Frame, path: &Path, offset: u64, with_points: bool) -> Result<WaymoFrame> {
        let at = |what: &str| format!("record at byte {offset}: {what}");
        let ctx = f.context.clone().unwrap_or_default();
        let stats = ctx.stats.clone().unwrap_or_default();
        let pose = match &f.pose {
            Some(t) => mat4(t, path, &at("Frame.pose"))?,
            None => IDENTITY,
        };
        let mut lasers = Vec::with_capacity(ctx.laser_calibrations.len());
        for c in &ctx.laser_calibrations {
            let name = c.name.unwrap_or(0);
            let extrinsic = match &c.extrinsic {
                Some(t) => mat4(t, path, &at(&format!("laser {} extrinsic", proto::laser_name(name))))?,
                None => IDENTITY,
            };
            lasers.push(LaserInfo {
                name,
                beam_inclinations: c.beam_inclinations.clone(),
                beam_inclination_min: c.beam_inclination_min.unwrap_or(0.0),
                beam_inclination_max: c.beam_inclination_max.unwrap_or(0.0),
                extrinsic,
                has_extrinsic: c.extrinsic.is_some(),
            });
        }
        lasers.sort_by_key(|l| l.name);
        let labels = f.laser_labels.iter().map(label_from_proto).collect();
        let mut frame = WaymoFrame {
            context_name: ctx.name.clone().unwrap_or_default(),
            timestamp_micros: f.timestamp_micros.unwrap_or(0),
            location: stats.location.unwrap_or_default(),
            time_of_day: stats.time_of_day.unwrap_or_default(),
            weather: stats.weather.unwrap_or_default(),
            pose,
            lasers,
            labels,
            points: Vec::new(),
            range_images: 0,
        };
        if with_points {
            frame.decode_points(f, path, offset)?;
        }
        Ok(frame)
    }

    fn decode_points(&mut self, f: &proto::Frame, path: &Path, offset: u64) -> Result<()> {
        let mut lasers: Vec<&proto::Laser> = f.lasers.iter().collect();
        lasers.sort_by_key(|l| l.name.unwrap_or(0));
        for laser in lasers {
            let name = laser.name.unwrap_or(0);
            let lname = proto::laser_name(name);
            let what = |s: &str| format!("record at byte {offset}: laser {lname} {s}");
            let returns = [&laser.ri_return1, &laser.ri_return2];
            let images: Vec<Option<Matrix>> = returns
                .iter()
                .enumerate()
                .map(|(i, ri)| match ri.as_ref().and_then(|r| r.range_image_compressed.as_deref()) {
                    Some(b) if !b.is_empty() => {
                        Matrix::from_compressed(b, 4, path, &what(&format!("return {} range image", i + 1))).map(Some)
                    }
                    _ => Ok(None),
                })
                .collect::<Result<_>>()?;
            let Some(height) = images.iter().flatten().map(|m| m.height).next() else { continue };
            let calib = self
                .lasers
                .iter()
                .find(|l| l.name == name)
                .ok_or_else(|| Error::data(path, what("has range images but no calibration")))?;
            if !calib.has_extrinsic {
                return Err(Error::data(path, what("has range images but its calibration has no extrinsic")));
            }
            let inclinations = range_image::row_inclinations(
                &calib.beam_inclinations,
                calib.beam_inclination_min,
                calib.beam_inclination_max,
                height,
                path,
                &what("calibration"),
            )?;
            let geom = LaserGeometry { extrinsic: calib.extrinsic, inclinations };
            let pose_img = match (name, laser.ri_return1.as_ref().and_then(|r| r.range_image_pose_compressed.as_deref())) {
                (proto::LASER_TOP, Some(b)) if !b.is_empty() => {
                    if f.pose.is_none() {
                        return Err(Error::data(path, what("has per-pixel poses but the frame has no pose")));
                    }
                    Some(Matrix::from_compressed(b, 6, path, &what("range image pose"))?)
                }
                _ => None,
            };
            let frame_pose = self.pose;
            let pixel_poses = pose_img.as_ref().map(|poses| PixelPoses { poses, frame_pose: &frame_pose });
            for (ret, img) in images.iter().enumerate() {
                if let Some(img) = img {
                    if img.height != height {
                        return Err(Error::data(path, what("returns have different heights")));
                    }
                    range_image::range_image_to_points(
                        img,
                        &geom,
                        pixel_poses.as_ref(),
                        name.clamp(0, 255) as u8,
                        ret as u8,
                        &mut self.points,
                        path,
                    )?;
                    self.range_images += 1;
                }
            }
        }
        Ok(())
    }

    /// The frame's vehicle → global pose (from the 4×4).
    pub fn vehicle_to_global(&self) -> Pose {
        Pose::from_matrix4(&self.pose)
    }

    /// `context_name:timestamp`.
    pub fn id(&self) -> String {
        format!("{}:{}", self.context_name, self.timestamp_micros)
    }

    /// Points as `[x, y, z, tanh(intensity), Δt]` in the vehicle frame.
    pub fn scan_points(&self, dt: f32) -> Vec<Point> {
        self.points.iter().map(|p| [p.xyz[0], p.xyz[1], p.xyz[2], p.intensity.tanh(), dt]).collect()
    }

    /// Annotations in the vehicle frame.
    pub fn annotations(&self, classes: WaymoClasses) -> Vec<Annotation> {
        self.labels
            .iter()
            .map(|l| Annotation {
                bbox: l.bbox,
                label: WaymoType::from_i32(l.type_id).and_then(|t| classes.label(t)),
                category: type_name(l.type_id),
                instance: l.id.clone(),
                num_lidar_pts: l.num_lidar_points,
                attribute: String::new(),
                difficulty: l.detection_difficulty,
            })
            .collect()
    }

    /// Single-sweep scan: LiDAR frame = vehicle frame (`lidar_to_ego` identity), `lidar_to_global` = pose.
    pub fn to_scan(&self, classes: WaymoClasses) -> Scan {
        Scan {
            id: self.id(),
            scene: self.context_name.clone(),
            timestamp_us: self.timestamp_micros,
            points: self.scan_points(0.0),
            ring: Some(self.points.iter().map(|p| p.row.min(255) as u8).collect()),
            semantic: None,
            panoptic: None,
            boxes: self.annotations(classes),
            lidar_to_global: self.vehicle_to_global(),
            lidar_to_ego: Pose::IDENTITY,
        }
    }
}

/// Merge earlier frames into `scan` (built from the keyframe): each earlier frame's points are taken to
/// the global frame by its pose and into the keyframe's vehicle frame by the inverse keyframe pose;
/// Δt = (t_key − t_sweep) in seconds. `sweeps` are ordered newest first.
pub fn merge_sweeps(scan: &mut Scan, key: &WaymoFrame, sweeps: &[WaymoFrame]) {
    let key_inv = range_image::rigid_inverse(&key.pose);
    for s in sweeps {
        let m = range_image::mat_mul(&key_inv, &s.pose);
        let dt = ((key.timestamp_micros - s.timestamp_micros) as f64 * 1e-6) as f32;
        scan.points.reserve(s.points.len());
        for p in &s.points {
            let q = range_image::apply(&m, [p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64]);
            let q = [q[0] as f32, q[1] as f32, q[2] as f32];
            // Poses are validated when read, so this drops only points a far pose carries out of range.
            if !crate::geom::voxel::plausible(q) {
                continue;
            }
            scan.points.push([q[0], q[1], q[2], p.intensity.tanh(), dt]);
            if let Some(ring) = scan.ring.as_mut() {
                ring.push(p.row.min(255) as u8);
            }
        }
    }
}

fn label_from_proto(l: &proto::Label) -> WaymoLabel {
    let b = l.r#box.clone().unwrap_or_default();
    let md = l.metadata.clone();
    let speed = md.as_ref().map(|m| [m.speed_x, m.speed_y, m.speed_z]);
    let accel = md.as_ref().map(|m| [m.accel_x, m.accel_y, m.accel_z]);
    let v = |a: Option<[Option<f64>; 3]>| a.map(|a| a.map(|x| x.unwrap_or(0.0))).unwrap_or([f64::NAN; 3]);
    let speed = v(speed);
    let mut bbox = Box3d::new(
        [b.center_x.unwrap_or(0.0), b.center_y.unwrap_or(0.0), b.center_z.unwrap_or(0.0)],
        [b.length.unwrap_or(0.0), b.width.unwrap_or(0.0), b.height.unwrap_or(0.0)],
        b.heading.unwrap_or(0.0),
    );
    bbox.velocity = [speed[0], speed[1]];
    WaymoLabel {
        bbox,
        type_id: l.r#type.unwrap_or(0),
        id: l.id.clone().unwrap_or_default(),
        detection_difficulty: l.detection_difficulty_level.unwrap_or(0),
        tracking_difficulty: l.tracking_difficulty_level.unwrap_or(0),
        num_lidar_points: l.num_lidar_points_in_box.map(i64::from).unwrap_or(-1),
        num_top_lidar_points: l.num_top_lidar_points_in_box.map(i64::from).unwrap_or(-1),
        speed,
        accel: v(accel),
    }
}

/// Build a `Label` proto from a vehicle-frame box (for writing Objects files and synthetic frames).
pub fn label_to_proto(bbox: &Box3d, type_id: i32, id: &str, num_lidar_points: Option<i32>) -> proto::Label {
    proto::Label {
        r#box: Some(proto::LabelBox {
            center_x: Some(bbox.center[0]),
            center_y: Some(bbox.center[1]),
            center_z: Some(bbox.center[2]),
            width: Some(bbox.size[1]),
            length: Some(bbox.size[0]),
            height: Some(bbox.size[2]),
            heading: Some(bbox.yaw),
        }),
        metadata: (bbox.velocity[0].is_finite() && bbox.velocity[1].is_finite()).then(|| proto::LabelMetadata {
            speed_x: Some(bbox.velocity[0]),
            speed_y: Some(bbox.velocity[1]),
            ..Default::default()
        }),
        r#type: Some(type_id),
        id: (!id.is_empty()).then(|| id.to_string()),
        num_lidar_points_in_box: num_lidar_points,
        ..Default::default()
    }
}
