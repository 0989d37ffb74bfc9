//! Foxglove schemas (`foxglove/*.proto`, proto3, package `foxglove`) as hand-written prost messages, and
//! `foxglove.PointCloud` decoding in both MCAP encodings:
//! * `protobuf`: `PointCloud { Timestamp timestamp = 1; string frame_id = 2; Pose pose = 3;
//!   fixed32 point_stride = 4; repeated PackedElementField fields = 5; bytes data = 6 }`,
//!   `PackedElementField { string name = 1; fixed32 offset = 2; NumericType type = 3 }`.
//! * `json`: the same field names, `timestamp: {sec, nsec}`, `type` as the enum number or name, and
//!   `data` base64 (RFC 4648, padding optional).
//!
//! The point data is little endian, one packed point every `point_stride` bytes, a single row.
use crate::data::mcap::cloud::{self, Cloud, Field, Layout, NumKind};
use prost::Message;
use prost_types::{Duration, Timestamp};

#[derive(Clone, PartialEq, Message)]
pub struct Vector3 {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
    #[prost(double, tag = "3")]
    pub z: f64,
}

#[derive(Clone, PartialEq, Message)]
pub struct Quaternion {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
    #[prost(double, tag = "3")]
    pub z: f64,
    #[prost(double, tag = "4")]
    pub w: f64,
}

#[derive(Clone, PartialEq, Message)]
pub struct Pose {
    #[prost(message, optional, tag = "1")]
    pub position: Option<Vector3>,
    #[prost(message, optional, tag = "2")]
    pub orientation: Option<Quaternion>,
}

#[derive(Clone, PartialEq, Message)]
pub struct PackedElementField {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(fixed32, tag = "2")]
    pub offset: u32,
    /// `NumericType`: UINT8 1, INT8 2, UINT16 3, INT16 4, UINT32 5, INT32 6, FLOAT32 7, FLOAT64 8.
    #[prost(int32, tag = "3")]
    pub r#type: i32,
}

#[derive(Clone, PartialEq, Message)]
pub struct PointCloud {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "2")]
    pub frame_id: String,
    #[prost(message, optional, tag = "3")]
    pub pose: Option<Pose>,
    #[prost(fixed32, tag = "4")]
    pub point_stride: u32,
    #[prost(message, repeated, tag = "5")]
    pub fields: Vec<PackedElementField>,
    #[prost(bytes = "vec", tag = "6")]
    pub data: Vec<u8>,
}

#[derive(Clone, PartialEq, Message)]
pub struct FrameTransform {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "2")]
    pub parent_frame_id: String,
    #[prost(string, tag = "3")]
    pub child_frame_id: String,
    #[prost(message, optional, tag = "4")]
    pub translation: Option<Vector3>,
    #[prost(message, optional, tag = "5")]
    pub rotation: Option<Quaternion>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Color {
    #[prost(double, tag = "1")]
    pub r: f64,
    #[prost(double, tag = "2")]
    pub g: f64,
    #[prost(double, tag = "3")]
    pub b: f64,
    #[prost(double, tag = "4")]
    pub a: f64,
}

#[derive(Clone, PartialEq, Message)]
pub struct CubePrimitive {
    #[prost(message, optional, tag = "1")]
    pub pose: Option<Pose>,
    #[prost(message, optional, tag = "2")]
    pub size: Option<Vector3>,
    #[prost(message, optional, tag = "3")]
    pub color: Option<Color>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TextPrimitive {
    #[prost(message, optional, tag = "1")]
    pub pose: Option<Pose>,
    #[prost(bool, tag = "2")]
    pub billboard: bool,
    #[prost(double, tag = "3")]
    pub font_size: f64,
    #[prost(bool, tag = "4")]
    pub scale_invariant: bool,
    #[prost(message, optional, tag = "5")]
    pub color: Option<Color>,
    #[prost(string, tag = "6")]
    pub text: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct KeyValuePair {
    #[prost(string, tag = "1")]
    pub key: String,
    #[prost(string, tag = "2")]
    pub value: String,
}

/// `SceneEntity` with the fields ghostpoint writes (the other primitive lists, 7, 9–12 and 14, are never
/// set and are left out of the struct and of the descriptor in [`crate::data::mcap::descriptor`]).
#[derive(Clone, PartialEq, Message)]
pub struct SceneEntity {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "2")]
    pub frame_id: String,
    #[prost(string, tag = "3")]
    pub id: String,
    #[prost(message, optional, tag = "4")]
    pub lifetime: Option<Duration>,
    #[prost(bool, tag = "5")]
    pub frame_locked: bool,
    #[prost(message, repeated, tag = "6")]
    pub metadata: Vec<KeyValuePair>,
    #[prost(message, repeated, tag = "8")]
    pub cubes: Vec<CubePrimitive>,
    #[prost(message, repeated, tag = "13")]
    pub texts: Vec<TextPrimitive>,
}

#[derive(Clone, PartialEq, Message)]
pub struct SceneEntityDeletion {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    /// 0 MATCHING_ID, 1 ALL.
    #[prost(int32, tag = "2")]
    pub r#type: i32,
    #[prost(string, tag = "3")]
    pub id: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct SceneUpdate {
    #[prost(message, repeated, tag = "1")]
    pub deletions: Vec<SceneEntityDeletion>,
    #[prost(message, repeated, tag = "2")]
    pub entities: Vec<SceneEntity>,
}

/// A foxglove `Pose` as a rigid transform (missing parts are identity; the quaternion is normalised).
pub fn to_pose(p: &Pose) -> crate::geom::transform::Pose {
    use crate::geom::transform::{Pose as P, Quat};
    let t = p.position.clone().unwrap_or_default();
    let q = p.orientation.as_ref().map_or(Quat::IDENTITY, |q| Quat { w: q.w, x: q.x, y: q.y, z: q.z });
    let q = if q.norm() > 1e-12 && q.norm().is_finite() { q.normalized() } else { Quat::IDENTITY };
    P::new(q, [t.x, t.y, t.z])
}

pub fn timestamp_ns(t: &Option<Timestamp>) -> i64 {
    t.as_ref().map_or(0, |t| t.seconds.saturating_mul(1_000_000_000).saturating_add(t.nanos as i64))
}

pub fn timestamp_from_ns(ns: i64) -> Timestamp {
    Timestamp { seconds: ns.div_euclid(1_000_000_000), nanos: ns.rem_euclid(1_000_000_000) as i32 }
}

impl PointCloud {
    pub fn layout(&self) -> Result<Layout, String> {
        let mut fields = Vec::with_capacity(self.fields.len());
        for f in &self.fields {
            let kind = NumKind::from_foxglove(f.r#type)
                .ok_or_else(|| format!("field {:?}: unknown numeric type {}", f.name, f.r#type))?;
            fields.push(Field { name: f.name.clone(), offset: f.offset, kind });
        }
        if self.point_stride == 0 {
            return Err(if self.data.is_empty() { "empty cloud with point_stride 0".into() } else { "point_stride is 0".into() });
        }
        let width = self.data.len() / self.point_stride as usize;
        let width = u32::try_from(width).map_err(|_| "too many points".to_string())?;
        Ok(Layout {
            fields,
            point_step: self.point_stride,
            width,
            height: 1,
            row_step: self.data.len() as u32,
            big_endian: false,
        })
    }

    /// Points in `frame_id`: the packed points are relative to `pose` (the cloud's origin in that frame),
    /// which is applied when it is not the identity.
    pub fn to_cloud(&self) -> Result<Cloud, String> {
        let mut c = cloud::decode(&self.layout()?, &self.data)?;
        c.frame_id = self.frame_id.clone();
        c.stamp_ns = timestamp_ns(&self.timestamp);
        if let Some(pose) = self.pose.as_ref().map(to_pose).filter(|p| *p != crate::geom::transform::Pose::IDENTITY) {
            let m = pose.to_affine_f32();
            for p in &mut c.points {
                let q = [p[0], p[1], p[2]];
                for (r, row) in m.iter().enumerate() {
                    p[r] = row[0] * q[0] + row[1] * q[1] + row[2] * q[2] + row[3];
                }
            }
            // The pose is applied after the decoder's filter: a far or non-finite one drops points here.
            let keep: Vec<bool> = c.points.iter().map(|p| crate::geom::voxel::plausible([p[0], p[1], p[2]])).collect();
            let dropped = keep.iter().filter(|k| !**k).count();
            if dropped > 0 {
                retain_by(&mut c.points, &keep);
                if let Some(r) = c.ring.as_mut() {
                    retain_by(r, &keep);
                }
                if let Some(t) = c.time.as_mut() {
                    retain_by(t, &keep);
                }
                c.skipped_non_finite += dropped;
            }
        }
        Ok(c)
    }
}

/// Keep the elements of `v` whose flag in `keep` is set (same length, or `v` is left as is).
fn retain_by<T>(v: &mut Vec<T>, keep: &[bool]) {
    if v.len() == keep.len() {
        let mut k = keep.iter();
        v.retain(|_| *k.next().unwrap_or(&true));
    }
}

/// Decode a protobuf `foxglove.PointCloud` message.
pub fn decode_protobuf(msg: &[u8]) -> Result<PointCloud, String> {
    PointCloud::decode(msg).map_err(|e| format!("foxglove.PointCloud: invalid protobuf: {e}"))
}

/// Decode a JSON `foxglove.PointCloud` message.
pub fn decode_json(msg: &[u8]) -> Result<PointCloud, String> {
    let v: serde_json::Value = serde_json::from_slice(msg).map_err(|e| format!("foxglove.PointCloud: invalid JSON: {e}"))?;
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(0.0);
    let ts = &v["timestamp"];
    let nsec = if ts["nsec"].is_null() { &ts["nanos"] } else { &ts["nsec"] };
    let sec = if ts["sec"].is_null() { &ts["seconds"] } else { &ts["sec"] };
    let mut fields = Vec::new();
    for f in v["fields"].as_array().map(|a| a.as_slice()).unwrap_or(&[]) {
        let t = match &f["type"] {
            serde_json::Value::String(s) => match s.as_str() {
                "UINT8" => 1,
                "INT8" => 2,
                "UINT16" => 3,
                "INT16" => 4,
                "UINT32" => 5,
                "INT32" => 6,
                "FLOAT32" => 7,
                "FLOAT64" => 8,
                other => return Err(format!("field type {other:?} unknown")),
            },
            x => num(x) as i32,
        };
        let offset = f["offset"].as_u64().ok_or("field without numeric offset")?;
        fields.push(PackedElementField {
            name: f["name"].as_str().unwrap_or("").to_string(),
            offset: u32::try_from(offset).map_err(|_| "field offset too large".to_string())?,
            r#type: t,
        });
    }
    let p = &v["pose"];
    let pose = (!p.is_null()).then(|| Pose {
        position: Some(Vector3 { x: num(&p["position"]["x"]), y: num(&p["position"]["y"]), z: num(&p["position"]["z"]) }),
        orientation: Some(Quaternion {
            x: num(&p["orientation"]["x"]),
            y: num(&p["orientation"]["y"]),
            z: num(&p["orientation"]["z"]),
            w: if p["orientation"]["w"].is_null() { 1.0 } else { num(&p["orientation"]["w"]) },
        }),
    });
    Ok(PointCloud {
        timestamp: Some(Timestamp { seconds: num(sec) as i64, nanos: num(nsec) as i32 }),
        frame_id: v["frame_id"].as_str().unwrap_or("").to_string(),
        pose,
        point_stride: u32::try_from(v["point_stride"].as_u64().unwrap_or(0)).map_err(|_| "point_stride too large".to_string())?,
        fields,
        data: base64_decode(v["data"].as_str().unwrap_or(""))?,
    })
}

/// Standard base64 (RFC 4648 §4), padding optional, ASCII whitespace ignored.
pub fn base64_decode(s: &str) -> Result<Vec<u8>, String> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let mut out = Vec::with_capacity(s.len() / 4 * 3 + 3);
    let (mut acc, mut bits, mut pad) = (0u32, 0u32, 0usize);
    for (i, &c) in s.as_bytes().iter().enumerate() {
        if c.is_ascii_whitespace() {
            continue;
        }
        if c == b'=' {
            pad += 1;
            continue;
        }
        if pad > 0 {
            return Err(format!("base64: data after padding at character {i}"));
        }
        let v = val(c).ok_or_else(|| format!("base64: invalid character {:?} at {i}", c as char))?;
        acc = (acc << 6) | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    if bits >= 6 || pad > 2 {
        return Err("base64: truncated input".into());
    }
    Ok(out)
}

/// Standard base64 with padding.
pub fn base64_encode(b: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(b.len().div_ceil(3) * 4);
    for c in b.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_known_vectors() {
        for (plain, enc) in [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foobar", "Zm9vYmFy")] {
            assert_eq!(base64_encode(plain.as_bytes()), enc);
            assert_eq!(base64_decode(enc).unwrap(), plain.as_bytes());
        }
        assert_eq!(base64_decode("Zm8").unwrap(), b"fo");
        assert!(base64_decode("Z").is_err() && base64_decode("Zm9v!").is_err() && base64_decode("Zg==Zg").is_err());
    }

    #[test]
    fn json_and_protobuf_agree() {
        let mut data = Vec::new();
        for v in [1.0f32, 2.0, 3.0, 51.0, -1.0, -2.0, -3.0, 0.0] {
            data.extend(v.to_le_bytes());
        }
        let pc = PointCloud {
            timestamp: Some(Timestamp { seconds: 5, nanos: 7 }),
            frame_id: "lidar".into(),
            pose: None,
            point_stride: 16,
            fields: ["x", "y", "z", "intensity"]
                .iter()
                .enumerate()
                .map(|(i, n)| PackedElementField { name: n.to_string(), offset: 4 * i as u32, r#type: 7 })
                .collect(),
            data: data.clone(),
        };
        let from_pb = decode_protobuf(&pc.encode_to_vec()).unwrap().to_cloud().unwrap();
        let json = format!(
            r#"{{"timestamp":{{"sec":5,"nsec":7}},"frame_id":"lidar","point_stride":16,"fields":[{{"name":"x","offset":0,"type":7}},{{"name":"y","offset":4,"type":"FLOAT32"}},{{"name":"z","offset":8,"type":7}},{{"name":"intensity","offset":12,"type":7}}],"data":"{}"}}"#,
            base64_encode(&data)
        );
        let from_json = decode_json(json.as_bytes()).unwrap().to_cloud().unwrap();
        assert_eq!(from_pb, from_json);
        assert_eq!(from_pb.points, vec![[1.0, 2.0, 3.0, 0.2, 0.0], [-1.0, -2.0, -3.0, 0.0, 0.0]]);
        assert_eq!(from_pb.stamp_ns, 5_000_000_007);
        // A cloud origin 1 m up and turned 90° about z moves the points into frame_id.
        let mut posed = pc.clone();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        posed.pose = Some(Pose {
            position: Some(Vector3 { x: 0.0, y: 0.0, z: 1.0 }),
            orientation: Some(Quaternion { x: 0.0, y: 0.0, z: h, w: h }),
        });
        let c = posed.to_cloud().unwrap();
        let e = [-2.0, 1.0, 4.0];
        assert!((0..3).all(|k| (c.points[0][k] - e[k]).abs() < 1e-6), "{:?}", c.points[0]);
    }
}
