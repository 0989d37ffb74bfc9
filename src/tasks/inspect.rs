//! `ghostpoint inspect PATH`: says what PATH is and what is in it. `--json` output has a `kind` and
//! the fixed count keys `points`, `frames`, `labels_by_type`, `topics`, so scripts can read it.
use crate::data::classes::{lidarseg_class, lidarseg_is_thing, DetClass, NUSCENES_CATEGORIES};
use crate::eval::seg::panoptic::MIN_INST_POINTS;
use crate::data::nuscenes::db::NuScenesDb;
use crate::data::pcd;
use crate::error::{Error, Result};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;

/// Keyframe label files read for the lidarseg histogram at most (the rest are counted, not read).
const MAX_LIDARSEG_FILES: usize = 2000;

const KNOWN: &str = "known: .pcd.bin, nuScenes dataroot, Waymo .tfrecord, Waymo Objects (.bin), .mcap";

/// Detect and inspect `path`. Returns the JSON report, which always has `kind` and the fixed count
/// keys `points`, `frames`, `labels_by_type`, `topics`.
pub fn inspect(path: &Path, version: Option<&str>) -> Result<Value> {
    let mut v = inspect_any(path, version)?;
    if let Some(m) = v.as_object_mut() {
        m.entry("points").or_insert(json!(0));
        m.entry("frames").or_insert(json!(0));
        m.entry("labels_by_type").or_insert(json!({}));
        m.entry("topics").or_insert(json!([]));
    }
    Ok(v)
}

fn inspect_any(path: &Path, version: Option<&str>) -> Result<Value> {
    if path.is_file() {
        let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        if name.ends_with(".pcd.bin") {
            return inspect_pcd(path);
        }
        if name.ends_with(".mcap") {
            return Ok(crate::data::mcap::inspect_json(path)?);
        }
        if name.contains(".tfrecord") {
            return Ok(crate::data::waymo::inspect_json(path)?);
        }
        // Other files: a Waymo TFRecord (recognised by its header CRC) or Objects file.
        return crate::data::waymo::inspect_json(path)
            .map_err(|e| Error::data(path, format!("unknown file kind ({KNOWN}); as a Waymo file: {e}")));
    }
    if path.is_dir() {
        let version = match version {
            Some(v) => v.to_string(),
            None => detect_version(path)?,
        };
        return inspect_nuscenes(path, &version);
    }
    Err(Error::data(path, "no such file or directory"))
}

/// The single `<dataroot>/<version>/` folder holding `sample.json`.
pub fn detect_version(root: &Path) -> Result<String> {
    let mut found = Vec::new();
    for e in std::fs::read_dir(root).map_err(|e| Error::io(root, e))?.flatten() {
        if e.path().join("sample.json").is_file() {
            found.push(e.file_name().to_string_lossy().to_string());
        }
    }
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(Error::data(
            root,
            "not a nuScenes dataroot: no <version>/sample.json inside (known kinds: .pcd.bin file, nuScenes dataroot)",
        )),
        _ => Err(Error::config(
            "--version",
            format!("{} holds several versions ({}); choose one", root.display(), found.join(", ")),
        )),
    }
}

fn inspect_pcd(path: &Path) -> Result<Value> {
    let (pts, stats) = pcd::read(path)?;
    let mut lo = [f32::INFINITY; 5];
    let mut hi = [f32::NEG_INFINITY; 5];
    for p in &pts {
        for k in 0..5 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let rings: std::collections::BTreeSet<i64> = pts.iter().map(|p| p[4] as i64).collect();
    Ok(json!({
        "kind": "pcd_bin",
        "path": path.display().to_string(),
        "points": pts.len(),
        "non_finite_dropped": stats.non_finite,
        "frames": 1,
        "fields": ["x", "y", "z", "intensity", "ring"],
        "bounds": {"min": lo, "max": hi},
        "rings": rings.len(),
        "labels_by_type": {},
        "topics": [],
    }))
}

fn inspect_nuscenes(root: &Path, version: &str) -> Result<Value> {
    let db = NuScenesDb::load(root, version)?;
    let keyframes: Vec<&crate::data::nuscenes::schema::SampleData> =
        db.sample_lidar.iter().filter(|&&i| i != usize::MAX).map(|&i| &db.sample_data[i]).collect();
    let sweeps = db.sample_data.iter().filter(|sd| !sd.is_key_frame).count();
    // Points from file sizes (20 bytes a point), without reading the files.
    let mut points = 0u64;
    let mut missing = Vec::new();
    for sd in &keyframes {
        match std::fs::metadata(db.dataroot.join(&sd.filename)) {
            Ok(m) => points += m.len() / pcd::PCD_STRIDE as u64,
            Err(_) => missing.push(sd.filename.clone()),
        }
    }
    let mut by_class: BTreeMap<String, u64> = BTreeMap::new();
    let mut by_category: BTreeMap<String, u64> = BTreeMap::new();
    for a in &db.sample_annotation {
        let cat = &db.category_of_instance(&a.instance_token).name;
        *by_category.entry(cat.clone()).or_default() += 1;
        let key = DetClass::from_category(cat).map(|c| c.name().to_string()).unwrap_or_else(|| "ignored".into());
        *by_class.entry(key).or_default() += 1;
    }
    let mut seg_hist = vec![0u64; 256];
    let mut seg_read = 0;
    for lf in db.lidarseg.iter().take(MAX_LIDARSEG_FILES) {
        let bytes = crate::util::files::read(db.dataroot.join(&lf.filename))?;
        for b in bytes {
            seg_hist[b as usize] += 1;
        }
        seg_read += 1;
    }
    let names: BTreeMap<u32, String> = db.category.iter().filter_map(|c| c.index.map(|i| (i, c.name.clone()))).collect();
    let lidarseg: BTreeMap<String, u64> = seg_hist
        .iter()
        .enumerate()
        .filter(|(_, &n)| n > 0)
        .map(|(i, &n)| {
            (
                names
                    .get(&(i as u32))
                    .cloned()
                    .unwrap_or_else(|| NUSCENES_CATEGORIES.get(i).map(|c| c.0.to_string()).unwrap_or(format!("#{i}"))),
                n,
            )
        })
        .collect();
    let scenes: Vec<Value> =
        db.scene.iter().map(|s| json!({"name": s.name, "samples": s.nbr_samples, "description": s.description})).collect();
    Ok(json!({
        "kind": "nuscenes",
        "dataroot": root.display().to_string(),
        "version": version,
        "points": points,
        "frames": keyframes.len(),
        "scenes": db.scene.len(),
        "samples": db.sample.len(),
        "sweeps": sweeps,
        "annotations": db.sample_annotation.len(),
        "instances": db.instance.len(),
        "labels_by_type": by_class,
        "categories": by_category,
        "lidarseg_files": db.lidarseg.len(),
        "lidarseg_files_read": seg_read,
        "lidarseg_points_by_class": lidarseg,
        "panoptic_files": db.panoptic.len(),
        "box_lidar_points": box_lidar_points(&db),
        "thing_segments": thing_segments(&db)?,
        "maps": db.map.len(),
        "splits": db.splits.as_ref().map(|s| s.iter().map(|(k, v)| (k.clone(), json!(v.len()))).collect::<serde_json::Map<_, _>>()),
        "missing_keyframe_files": missing,
        "scene_list": scenes,
        "topics": [],
    }))
}

/// Bucket edges of the point counts: 0, 1–4, 5–14 and at least the devkit's `min_inst_points` (15),
/// below which a panoptic segment is neither matched nor penalised.
const POINT_BUCKETS: [(&str, u64); 4] = [("0", 0), ("1-4", 1), ("5-14", 5), ("15+", MIN_INST_POINTS)];

fn bucket_counts(counts: impl Iterator<Item = u64>) -> Value {
    let mut n = [0u64; POINT_BUCKETS.len()];
    for c in counts {
        // The last bucket whose lower edge is ≤ c (edge 0 always is).
        let b = POINT_BUCKETS.iter().rposition(|&(_, lo)| c >= lo).unwrap_or(0);
        n[b] += 1;
    }
    POINT_BUCKETS.iter().zip(n).map(|(&(k, _), v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>().into()
}

/// Annotations by their `num_lidar_pts`: how many boxes a detector and a panoptic scorer can see.
fn box_lidar_points(db: &NuScenesDb) -> Value {
    bucket_counts(db.sample_annotation.iter().map(|a| a.num_lidar_pts.max(0) as u64))
}

/// Thing segments of the panoptic ground truth (a thing class, instance ≠ 0) by their point count,
/// over the first `MAX_LIDARSEG_FILES` keyframes, with the number of files read.
fn thing_segments(db: &NuScenesDb) -> Result<Value> {
    // Thing classes by the category's lidarseg index, built once.
    let things: std::collections::HashSet<u32> = db
        .category
        .iter()
        .filter_map(|c| Some((c.index?, lidarseg_class(&c.name)?)))
        .filter(|&(_, class)| lidarseg_is_thing(class))
        .map(|(i, _)| i)
        .collect();
    let mut sizes = Vec::new();
    let mut read = 0;
    for pf in db.panoptic.iter().take(MAX_LIDARSEG_FILES) {
        let mut per_segment: BTreeMap<u16, u64> = BTreeMap::new();
        for v in crate::util::npz::read_npz_u16(&db.dataroot.join(&pf.filename))? {
            if v % 1000 != 0 {
                *per_segment.entry(v).or_default() += 1;
            }
        }
        sizes.extend(per_segment.into_iter().filter(|&(v, _)| things.contains(&u32::from(v / 1000))).map(|(_, n)| n));
        read += 1;
    }
    Ok(json!({"files_read": read, "segments": sizes.len(), "by_points": bucket_counts(sizes.into_iter())}))
}

/// The human-readable rendering of a report.
pub fn render(v: &Value) -> String {
    let mut s = String::new();
    let kind = v["kind"].as_str().unwrap_or("?");
    match kind {
        "pcd_bin" => {
            s += &format!("{} (.pcd.bin, fields x y z intensity ring)\n", v["path"].as_str().unwrap_or(""));
            s += &format!(
                "  points: {}  (non-finite dropped: {})\n  rings: {}\n",
                v["points"], v["non_finite_dropped"], v["rings"]
            );
            let (lo, hi) = (&v["bounds"]["min"], &v["bounds"]["max"]);
            for (k, name) in ["x", "y", "z", "intensity", "ring"].iter().enumerate() {
                s += &format!(
                    "  {name:>9}: [{:.2}, {:.2}]\n",
                    lo[k].as_f64().unwrap_or(f64::NAN),
                    hi[k].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        "nuscenes" => {
            s += &format!("nuScenes {} at {}\n", v["version"].as_str().unwrap_or(""), v["dataroot"].as_str().unwrap_or(""));
            s += &format!(
                "  scenes {}  samples (keyframes) {}  sweeps {}  keyframe points {}\n  annotations {}  instances {}  maps {}\n",
                v["scenes"], v["samples"], v["sweeps"], v["points"], v["annotations"], v["instances"], v["maps"]
            );
            s += "  boxes per detection class:\n";
            if let Some(m) = v["labels_by_type"].as_object() {
                for (k, n) in m {
                    s += &format!("    {k:>22}: {n}\n");
                }
            }
            s += &format!("  lidarseg: {} files ({} read), points per class:\n", v["lidarseg_files"], v["lidarseg_files_read"]);
            if let Some(m) = v["lidarseg_points_by_class"].as_object() {
                for (k, n) in m {
                    s += &format!("    {k:>36}: {n}\n");
                }
            }
            let buckets = |b: &Value| -> String {
                POINT_BUCKETS.iter().map(|&(k, _)| format!("{k}: {}", b[k])).collect::<Vec<_>>().join(", ")
            };
            s += &format!("  boxes by lidar points: {}\n", buckets(&v["box_lidar_points"]));
            let t = &v["thing_segments"];
            if t["files_read"].as_u64().unwrap_or(0) > 0 {
                s += &format!(
                    "  panoptic thing segments: {} in {} files, by points: {}\n",
                    t["segments"],
                    t["files_read"],
                    buckets(&t["by_points"])
                );
            }
            if let Some(m) = v["splits"].as_object() {
                let parts: Vec<String> = m.iter().map(|(k, n)| format!("{k} ({n} scenes)")).collect();
                s += &format!("  splits: {}\n", parts.join(", "));
            }
            if let Some(m) = v["missing_keyframe_files"].as_array() {
                if !m.is_empty() {
                    s += &format!("  WARNING: {} keyframe files missing, e.g. {}\n", m.len(), m[0]);
                }
            }
        }
        "waymo_tfrecord" | "waymo_objects" => s += &crate::data::waymo::inspect::render_text(v),
        "mcap" => s += &crate::data::mcap::inspect::render_text(v),
        _ => s += &serde_json::to_string_pretty(v).unwrap_or_default(),
    }
    s
}
