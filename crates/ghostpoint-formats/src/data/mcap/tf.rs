//! Transforms from an MCAP file: `foxglove.FrameTransform` (protobuf) and `tf2_msgs/msg/TFMessage`
//! (CDR: `TransformStamped[] transforms`, each `Header header, string child_frame_id,
//! Transform { Vector3 translation; Quaternion rotation (x, y, z, w) }`, all float64). Each transform
//! maps points of the child frame into the parent frame (ROS convention).
//!
//! [`TfTree::lookup`] chains child → parent transforms up to the root, taking for each link the
//! transform nearest in time at or before the query (or the first one, for queries before it) —
//! exact for static transforms and for the odometry rates sweep merging needs.
use crate::data::mcap::cdr::{self, CdrReader};
use crate::data::mcap::foxglove::{self, FrameTransform};
use crate::geom::transform::{Pose, Quat};
use prost::Message;
use std::collections::BTreeMap;

#[derive(Debug, Clone, PartialEq)]
pub struct StampedTransform {
    pub stamp_ns: i64,
    pub parent: String,
    pub child: String,
    /// Child → parent.
    pub pose: Pose,
}

/// `tf2_msgs/msg/TFMessage` in CDR.
pub fn decode_tf_message(msg: &[u8]) -> Result<Vec<StampedTransform>, String> {
    let mut r = CdrReader::new(msg)?;
    let n = r.seq_len(64, "transforms")?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let stamp_ns = cdr::read_time(&mut r, "header.stamp")?;
        let parent = r.string("header.frame_id")?;
        let child = r.string("child_frame_id")?;
        let t = [r.f64("translation.x")?, r.f64("translation.y")?, r.f64("translation.z")?];
        let (x, y, z, w) = (r.f64("rotation.x")?, r.f64("rotation.y")?, r.f64("rotation.z")?, r.f64("rotation.w")?);
        out.push(StampedTransform { stamp_ns, parent, child, pose: Pose::new(quat(w, x, y, z), t) });
    }
    Ok(out)
}

fn quat(w: f64, x: f64, y: f64, z: f64) -> Quat {
    let q = Quat { w, x, y, z };
    if q.norm() > 1e-12 && q.norm().is_finite() {
        q.normalized()
    } else {
        Quat::IDENTITY
    }
}

/// `foxglove.FrameTransform` in protobuf.
pub fn decode_frame_transform(msg: &[u8]) -> Result<StampedTransform, String> {
    let f = FrameTransform::decode(msg).map_err(|e| format!("foxglove.FrameTransform: invalid protobuf: {e}"))?;
    let t = f.translation.unwrap_or_default();
    let q = f.rotation.map_or(Quat::IDENTITY, |q| quat(q.w, q.x, q.y, q.z));
    Ok(StampedTransform {
        stamp_ns: foxglove::timestamp_ns(&f.timestamp),
        parent: f.parent_frame_id,
        child: f.child_frame_id,
        pose: Pose::new(q, [t.x, t.y, t.z]),
    })
}

/// Time-indexed transform tree.
#[derive(Debug, Clone, Default)]
pub struct TfTree {
    /// child → (stamp → (parent, child→parent)).
    links: BTreeMap<String, BTreeMap<i64, (String, Pose)>>,
}

impl TfTree {
    pub fn insert(&mut self, t: StampedTransform) {
        self.links.entry(t.child).or_default().insert(t.stamp_ns, (t.parent, t.pose));
    }
    pub fn is_empty(&self) -> bool {
        self.links.is_empty()
    }

    /// Pose of `frame` in its root frame at `stamp_ns` (frame → root), and the root's name.
    pub fn lookup(&self, frame: &str, stamp_ns: i64) -> Option<(String, Pose)> {
        let mut pose = Pose::IDENTITY;
        let mut cur = frame.to_string();
        for _ in 0..64 {
            let Some(by_time) = self.links.get(&cur) else {
                return (cur != frame).then_some((cur, pose));
            };
            let (parent, p) = by_time.range(..=stamp_ns).next_back().or_else(|| by_time.iter().next()).map(|(_, v)| v)?;
            pose = p.compose(&pose);
            cur = parent.clone();
        }
        None // a cycle
    }

    /// Transform taking points of `frame` at time `from_ns` into `frame` at time `to_ns` (both through
    /// the common root), when both lookups succeed in the same root.
    pub fn motion(&self, frame: &str, from_ns: i64, to_ns: i64) -> Option<Pose> {
        let (ra, a) = self.lookup(frame, from_ns)?;
        let (rb, b) = self.lookup(frame, to_ns)?;
        (ra == rb).then(|| b.inverse().compose(&a))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::mcap::cdr::CdrWriter;

    #[test]
    fn tf_message_cdr_and_chained_lookup() {
        let mut w = CdrWriter::new();
        w.u32(2);
        for (sec, parent, child, tx) in [(10, "odom", "base_link", 1.0), (10, "base_link", "lidar", 0.5)] {
            w.i32(sec);
            w.u32(0);
            w.string(parent);
            w.string(child);
            for v in [tx, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
                w.f64(v);
            }
        }
        let ts = decode_tf_message(&w.buf).unwrap();
        assert_eq!(ts.len(), 2);
        assert_eq!((ts[1].parent.as_str(), ts[1].child.as_str()), ("base_link", "lidar"));
        let mut tree = TfTree::default();
        for t in ts {
            tree.insert(t);
        }
        tree.insert(StampedTransform {
            stamp_ns: 20_000_000_000,
            parent: "odom".into(),
            child: "base_link".into(),
            pose: Pose::new(Quat::IDENTITY, [3.0, 0.0, 0.0]),
        });
        let (root, p) = tree.lookup("lidar", 10_000_000_000).unwrap();
        assert_eq!(root, "odom");
        assert!((p.translation[0] - 1.5).abs() < 1e-12);
        // Between 10 s and 20 s the vehicle moved 2 m: a point seen at 10 s sits 2 m behind at 20 s.
        let m = tree.motion("lidar", 10_000_000_000, 20_000_000_000).unwrap();
        assert!((m.apply([5.0, 0.0, 0.0])[0] - 3.0).abs() < 1e-12);
        assert!(tree.lookup("unknown", 0).is_none());
        assert!(decode_tf_message(&w.buf[..40]).is_err());
    }
}
