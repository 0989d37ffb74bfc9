//! `inspect` summary of an MCAP file: topics (schema, encodings, message counts), and for point-cloud
//! topics every message decoded (points per message).
use crate::data::mcap::decode::{self, CloudKind};
use crate::data::mcap::read::{IndexedBy, McapFile};
use crate::error::Result;
use serde_json::{json, Value};
use std::path::Path;

/// `{"kind": "mcap", "frames": point-cloud messages, "points": total, "topics": [{"topic", "schema",
/// "schema_encoding", "encoding", "messages", "points_per_message"}], "labels_by_type": {}}`.
pub fn inspect_mcap_json(path: impl AsRef<Path>) -> Result<Value> {
    let path = path.as_ref();
    let f = McapFile::open(path)?;
    let mut frames = 0usize;
    let mut points = 0usize;
    let mut topics = Vec::new();
    for c in f.channels.values() {
        let msgs = f.messages.get(&c.id).map(|v| v.as_slice()).unwrap_or(&[]);
        let mut per = Vec::new();
        if let Some(kind) = CloudKind::of(c) {
            for (i, m) in msgs.iter().enumerate() {
                let data = f.read_message(m)?;
                let cloud = decode::decode_cloud(&f, c, kind, i, &data)?;
                per.push(cloud.points.len());
            }
        }
        frames += per.len();
        points += per.iter().sum::<usize>();
        topics.push(json!({
            "topic": c.topic, "schema": c.schema_name, "schema_encoding": c.schema_encoding,
            "encoding": c.message_encoding, "messages": msgs.len(),
            "points_per_message": if CloudKind::of(c).is_some() { json!(per) } else { Value::Null },
        }));
    }
    Ok(json!({
        "kind": "mcap",
        "path": path.display().to_string(),
        "frames": frames,
        "points": points,
        "topics": topics,
        "metadata_records": f.metadata_records,
        "indexed_by": if f.indexed_by == IndexedBy::Summary { "summary" } else { "scan" },
        "labels_by_type": {},
    }))
}

/// Human-readable rendering.
pub fn render_text(v: &Value) -> String {
    let mut s = format!(
        "mcap: {}\n  point-cloud messages: {}, points: {}, metadata records: {} (indexed from {})\n",
        v["path"].as_str().unwrap_or(""),
        v["frames"],
        v["points"],
        v["metadata_records"],
        v["indexed_by"].as_str().unwrap_or("?")
    );
    for t in v["topics"].as_array().map(|a| a.as_slice()).unwrap_or(&[]) {
        s.push_str(&format!(
            "  {} [{} / {}] {} messages",
            t["topic"].as_str().unwrap_or(""),
            t["schema"].as_str().unwrap_or(""),
            t["encoding"].as_str().unwrap_or(""),
            t["messages"]
        ));
        if let Some(p) = t["points_per_message"].as_array() {
            let n: Vec<u64> = p.iter().filter_map(|x| x.as_u64()).collect();
            if let (Some(lo), Some(hi)) = (n.iter().min(), n.iter().max()) {
                s.push_str(&format!(", {lo}..{hi} points per message"));
            }
        }
        s.push('\n');
    }
    s
}

/// Same as [`inspect_mcap_json`] (the name every format module exports).
pub fn inspect_json(path: impl AsRef<Path>) -> Result<Value> {
    inspect_mcap_json(path)
}

/// [`inspect_json`] rendered as text.
pub fn inspect_text(path: impl AsRef<Path>) -> Result<String> {
    Ok(render_text(&inspect_json(path)?))
}
