//! `inspect` summaries of Waymo files: a TFRecord of `Frame`s or an `Objects` file, as JSON and as text.
use crate::data::waymo::frame::{type_name, WaymoFrame};
use crate::data::waymo::proto;
use crate::data::waymo::{objects, tfrecord};
use crate::error::Result;
use serde_json::{json, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Summary of a TFRecord of Frames: `{"kind": "waymo_tfrecord", "frames", "points", "labels_by_type",
/// "contexts", "lasers", "difficulty_by_level"}`. Every record's CRCs are verified and every range image
/// decoded (`points` is 0 for frames without range images).
pub fn inspect_tfrecord_json(path: impl AsRef<Path>) -> Result<Value> {
    let path = path.as_ref();
    let mut frames = 0usize;
    let mut points = 0usize;
    let mut range_images = 0usize;
    let mut by_type: BTreeMap<String, usize> = BTreeMap::new();
    let mut difficulty: BTreeMap<String, usize> = BTreeMap::new();
    let mut contexts = BTreeSet::new();
    let mut lasers: BTreeMap<i32, Value> = BTreeMap::new();
    let mut first_ts = None;
    let mut last_ts = None;
    for rec in tfrecord::RecordReader::open(path)? {
        let rec = rec?;
        let f = WaymoFrame::decode(&rec.payload, path, rec.pos.offset, true)?;
        frames += 1;
        points += f.points.len();
        range_images += f.range_images;
        first_ts.get_or_insert(f.timestamp_micros);
        last_ts = Some(f.timestamp_micros);
        contexts.insert(f.context_name.clone());
        for l in &f.labels {
            *by_type.entry(type_name(l.type_id)).or_insert(0) += 1;
            *difficulty.entry(format!("LEVEL_{}", l.detection_difficulty)).or_insert(0) += 1;
        }
        for l in &f.lasers {
            let incl = &l.beam_inclinations;
            let (lo, hi) = if incl.is_empty() {
                (l.beam_inclination_min, l.beam_inclination_max)
            } else {
                incl.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)))
            };
            let t = [l.extrinsic[0][3], l.extrinsic[1][3], l.extrinsic[2][3]];
            lasers.entry(l.name).or_insert_with(|| {
                json!({"name": proto::laser_name(l.name), "beam_inclinations": incl.len(),
                       "inclination_min": lo, "inclination_max": hi, "extrinsic_translation": t})
            });
        }
    }
    Ok(json!({
        "kind": "waymo_tfrecord",
        "path": path.display().to_string(),
        "frames": frames,
        "points": points,
        "range_images": range_images,
        "labels_by_type": by_type,
        "difficulty_by_level": difficulty,
        "contexts": contexts.into_iter().collect::<Vec<_>>(),
        "lasers": lasers.into_values().collect::<Vec<_>>(),
        "first_timestamp_micros": first_ts,
        "last_timestamp_micros": last_ts,
    }))
}

/// Summary of an `Objects` file: `{"kind": "waymo_objects", "frames" (distinct context, timestamp),
/// "labels_by_type", "objects"}`.
pub fn inspect_objects_json(path: impl AsRef<Path>) -> Result<Value> {
    let path = path.as_ref();
    let objs = objects::read_objects(path)?;
    let (by_type, frames) = objects::summarize(&objs);
    let contexts: BTreeSet<String> = objs.objects.iter().map(|o| o.context_name.clone().unwrap_or_default()).collect();
    Ok(json!({
        "kind": "waymo_objects",
        "path": path.display().to_string(),
        "frames": frames,
        "objects": objs.objects.len(),
        "labels_by_type": by_type,
        "contexts": contexts.into_iter().collect::<Vec<_>>(),
    }))
}

/// Human-readable rendering of either summary.
pub fn render_text(v: &Value) -> String {
    let mut s = String::new();
    let kind = v["kind"].as_str().unwrap_or("?");
    s.push_str(&format!("{kind}: {}\n", v["path"].as_str().unwrap_or("")));
    s.push_str(&format!("  frames: {}\n", v["frames"]));
    if kind == "waymo_objects" {
        s.push_str(&format!("  objects: {}\n", v["objects"]));
    } else {
        s.push_str(&format!("  points: {} (from {} range images)\n", v["points"], v["range_images"]));
    }
    if let Some(c) = v["contexts"].as_array() {
        for c in c {
            s.push_str(&format!("  context: {}\n", c.as_str().unwrap_or("")));
        }
    }
    if let Some(m) = v["labels_by_type"].as_object() {
        for (k, n) in m {
            s.push_str(&format!("  {k}: {n}\n"));
        }
    }
    if let Some(l) = v["lasers"].as_array() {
        for l in l {
            s.push_str(&format!(
                "  laser {}: {} beam inclinations, [{:.4}, {:.4}] rad, at {}\n",
                l["name"].as_str().unwrap_or("?"),
                l["beam_inclinations"],
                l["inclination_min"].as_f64().unwrap_or(f64::NAN),
                l["inclination_max"].as_f64().unwrap_or(f64::NAN),
                l["extrinsic_translation"]
            ));
        }
    }
    s
}

/// Summarise a Waymo file of either kind: a TFRecord when its first 12 bytes are a record header with a
/// valid length CRC, otherwise an `Objects` file.
pub fn inspect_json(path: impl AsRef<Path>) -> Result<Value> {
    let path = path.as_ref();
    let mut head = [0u8; 12];
    let is_tfrecord = std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
        .map(|_| tfrecord::masked_crc32c(&head[..8]).to_le_bytes() == head[8..12])
        .unwrap_or(false);
    if is_tfrecord {
        inspect_tfrecord_json(path)
    } else {
        inspect_objects_json(path)
    }
}

/// [`inspect_json`] rendered as text.
pub fn inspect_text(path: impl AsRef<Path>) -> Result<String> {
    Ok(render_text(&inspect_json(path)?))
}
