//! The segmentation metric files and their printed tables.
//!
//! * `lidarseg_metrics.json`: the dict `LidarSegEval.evaluate` returns (`iou_per_class`, `miou`,
//!   `freq_weighted_iou`, NaN as null), then `meta`;
//! * `panoptic_metrics.json`: `segmentation` nested as the devkit's `segmentation-result.json`, our
//!   `groups` (things / stuff means), then `meta`.
use super::lidarseg::LidarsegMetrics;
use super::panoptic::PanopticMetrics;
use crate::data::classes::LIDARSEG_CLASSES;
use crate::error::{Error, Result};
use serde::Serialize;
use std::path::Path;

/// Where a segmentation evaluation's numbers came from, written beside them.
#[derive(Debug, Clone, Serialize)]
pub struct SegMeta {
    pub dataroot: String,
    pub version: String,
    pub split: String,
    pub keyframes: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_inst_points: Option<u64>,
}

impl SegMeta {
    pub fn new(dataroot: &Path, version: &str, split: &str, keyframes: usize, min_inst_points: Option<u64>) -> SegMeta {
        SegMeta { dataroot: dataroot.display().to_string(), version: version.into(), split: split.into(), keyframes, min_inst_points }
    }
}

/// A metrics file's own keys, in their order, then `meta`.
#[derive(Serialize)]
struct WithMeta<'a, T: Serialize> {
    #[serde(flatten)]
    metrics: &'a T,
    meta: &'a SegMeta,
}

fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(v).map_err(|e| Error::runtime(format!("json: {e}")))?;
    bytes.push(b'\n');
    crate::util::files::write_atomic(path, &bytes)
}

/// `out/lidarseg_metrics.json`.
pub fn write_lidarseg(out: &Path, m: &LidarsegMetrics, meta: &SegMeta) -> Result<()> {
    write_json(&out.join("lidarseg_metrics.json"), &WithMeta { metrics: m, meta })
}

/// `out/panoptic_metrics.json`.
pub fn write_panoptic(out: &Path, m: &PanopticMetrics, meta: &SegMeta) -> Result<()> {
    write_json(&out.join("panoptic_metrics.json"), &WithMeta { metrics: &m.file(), meta })
}

fn pct(x: f64) -> String {
    if x.is_finite() {
        format!("{:6.2}", 100.0 * x)
    } else {
        "     –".into()
    }
}

/// The lidarseg metrics as a table (percent; – where the devkit has NaN).
pub fn render_lidarseg(m: &LidarsegMetrics) -> String {
    let mut s = format!("mIoU {}  fwIoU {}\n", pct(m.miou), pct(m.freq_weighted_iou));
    for (name, v) in LIDARSEG_CLASSES.iter().zip(&m.iou_per_class).skip(1) {
        s += &format!("  {name:<22} {}\n", pct(*v));
    }
    s
}

/// The panoptic metrics as a table (percent).
pub fn render_panoptic(m: &PanopticMetrics) -> String {
    let a = &m.all.means;
    let mut s = format!("PQ {}  SQ {}  RQ {}  mIoU {}  PQ† {}\n", pct(a.pq), pct(a.sq), pct(a.rq), pct(a.miou), pct(m.all.pq_dagger));
    for (things, label) in [(true, "things"), (false, "stuff")] {
        let g = m.group(things);
        s += &format!("  {label:<22} PQ {}  SQ {}  RQ {}  mIoU {}\n", pct(g.pq), pct(g.sq), pct(g.rq), pct(g.miou));
    }
    s += &format!("  {:<22} {:>6} {:>6} {:>6} {:>6}\n", "class", "PQ", "SQ", "RQ", "IoU");
    for (name, c) in LIDARSEG_CLASSES.iter().zip(&m.classes).skip(1) {
        s += &format!("  {name:<22} {} {} {} {}\n", pct(c.pq), pct(c.sq), pct(c.rq), pct(c.iou));
    }
    s
}
