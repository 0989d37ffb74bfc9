//! `ghostpoint eval nuscenes|waymo|lidarseg|panoptic`: the official detection and segmentation
//! metrics on any submission. nuScenes ground truth comes from a dataroot's tables (our loader); Waymo
//! ground truth and predictions are `Objects` files.
use crate::data::classes::WaymoType;
use crate::data::nuscenes::db::NuScenesDb;
use crate::data::waymo::objects::read_objects;
use crate::error::{Error, Result};
// Re-exported: callers of the library found it here before it moved to ghostpoint-eval.
pub use crate::eval::nuscenes::ground_truth::nuscenes_ground_truth;
use crate::data::classes::LIDARSEG_CLASSES;
use crate::eval::nuscenes::{self as nus, DetectionConfig};
use crate::eval::seg;
use crate::eval::waymo::{self, WaymoConfig, WaymoEvalBox, WaymoMetrics};
use crate::geom::boxes::Box3d;
use std::path::Path;

/// A breakdown of `eval nuscenes` beside the overall metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Breakdown {
    /// AP per ground-truth visibility level (`metrics_by_visibility.json`; see
    /// [`nus::metrics::evaluate_by_visibility`] for how matches across buckets count).
    Visibility,
}

/// `ghostpoint eval nuscenes`: writes metrics_summary.json and metrics_details.json into `out_dir`
/// (and `metrics_by_visibility.json` with `by`).
pub fn eval_nuscenes(
    dataroot: &Path,
    version: &str,
    split: &str,
    results: &Path,
    config: Option<&Path>,
    out_dir: &Path,
    by: Option<Breakdown>,
) -> Result<nus::Evaluation> {
    let db = NuScenesDb::load(dataroot, version)?;
    let gt = nuscenes_ground_truth(&db, split)?;
    let cfg = match config {
        Some(p) => DetectionConfig::from_json_file(p)?,
        None => DetectionConfig::default(),
    };
    cfg.check().map_err(|(k, m)| Error::config(k, m))?;
    let sub = nus::results::load_results(results, gt.samples.keys(), cfg.max_boxes_per_sample)?;
    let ev = nus::evaluate(&gt, &sub, &cfg)?;
    nus::write_outputs(out_dir, &ev)?;
    if by == Some(Breakdown::Visibility) {
        let buckets = nus::metrics::evaluate_by_visibility(&gt, &sub, &cfg)?;
        let bytes = nus::metrics::by_visibility_json(&buckets).map_err(|e| Error::runtime(format!("json: {e}")))?;
        crate::util::files::write_atomic(out_dir.join("metrics_by_visibility.json"), &bytes)?;
    }
    Ok(ev)
}

/// Where a segmentation evaluation's numbers came from, written beside them.
#[derive(serde::Serialize)]
struct SegMeta<'a> {
    dataroot: String,
    version: &'a str,
    split: &'a str,
    keyframes: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    min_inst_points: Option<u64>,
}

/// `ghostpoint eval lidarseg`: `OUT/lidarseg_metrics.json` with the devkit's `miou`,
/// `freq_weighted_iou` and `iou_per_class` (NaN as null) and a `meta` record.
pub fn eval_lidarseg(dataroot: &Path, version: &str, split: &str, predictions: &Path, out: &Path) -> Result<seg::lidarseg::LidarsegMetrics> {
    let db = NuScenesDb::load(dataroot, version)?;
    let (m, keyframes) = seg::files::evaluate_lidarseg(&db, split, predictions)?;
    let meta = SegMeta { dataroot: dataroot.display().to_string(), version, split, keyframes, min_inst_points: None };
    write_json(&out.join("lidarseg_metrics.json"), &WithMeta { metrics: &m, meta })?;
    Ok(m)
}

/// `ghostpoint eval panoptic`: `OUT/panoptic_metrics.json` nested as the devkit's
/// `segmentation-result.json`, with our `groups` (things / stuff means) and a `meta` record.
pub fn eval_panoptic(
    dataroot: &Path,
    version: &str,
    split: &str,
    predictions: &Path,
    out: &Path,
    min_inst_points: u64,
) -> Result<seg::panoptic::PanopticMetrics> {
    let db = NuScenesDb::load(dataroot, version)?;
    let (m, keyframes) = seg::files::evaluate_panoptic(&db, split, predictions, min_inst_points)?;
    let meta = SegMeta { dataroot: dataroot.display().to_string(), version, split, keyframes, min_inst_points: Some(min_inst_points) };
    write_json(&out.join("panoptic_metrics.json"), &WithMeta { metrics: &m.file(), meta })?;
    Ok(m)
}

/// A metrics file's own keys, in their order, then `meta`.
#[derive(serde::Serialize)]
struct WithMeta<'a, T: serde::Serialize> {
    #[serde(flatten)]
    metrics: &'a T,
    meta: SegMeta<'a>,
}

fn write_json(path: &Path, v: &impl serde::Serialize) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(v).map_err(|e| Error::runtime(format!("json: {e}")))?;
    bytes.push(b'\n');
    crate::util::files::write_atomic(path, &bytes)?;
    Ok(())
}

fn pct(x: f64) -> String {
    if x.is_finite() {
        format!("{:6.2}", 100.0 * x)
    } else {
        "     –".into()
    }
}

/// The lidarseg metrics as a table (percent; – where the devkit has NaN).
pub fn render_lidarseg(m: &seg::lidarseg::LidarsegMetrics) -> String {
    let mut s = format!("mIoU {}  fwIoU {}\n", pct(m.miou), pct(m.freq_weighted_iou));
    for (name, v) in LIDARSEG_CLASSES.iter().zip(&m.iou_per_class).skip(1) {
        s += &format!("  {name:<22} {}\n", pct(*v));
    }
    s
}

/// The panoptic metrics as a table (percent).
pub fn render_panoptic(m: &seg::panoptic::PanopticMetrics) -> String {
    let a = &m.all;
    let mut s = format!("PQ {}  SQ {}  RQ {}  mIoU {}  PQ† {}\n", pct(a.pq), pct(a.sq), pct(a.rq), pct(a.miou), pct(a.pq_dagger));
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

/// Waymo `Objects` → evaluation boxes (Waymo's box: length along the heading, width across).
pub fn waymo_boxes(path: &Path, prediction: bool) -> Result<Vec<WaymoEvalBox>> {
    let objs = read_objects(path)?;
    let mut out = Vec::with_capacity(objs.objects.len());
    for (i, o) in objs.objects.iter().enumerate() {
        let bad = |m: &str| Error::data(path, format!("object {i}: {m}"));
        let label = o.object.as_ref().ok_or_else(|| bad("no label"))?;
        let b = label.r#box.as_ref().ok_or_else(|| bad("no box"))?;
        let t = label.r#type.unwrap_or(0);
        let object_type = WaymoType::from_i32(t).ok_or_else(|| bad(&format!("unknown type {t}")))?;
        let get = |v: Option<f64>, name: &str| {
            v.filter(|x| x.is_finite()).ok_or_else(|| bad(&format!("missing or non-finite box.{name}")))
        };
        let size = |v: Option<f64>, name: &str| {
            get(v, name).and_then(|x| if x > 0.0 { Ok(x) } else { Err(bad(&format!("box.{name} = {x} must be positive"))) })
        };
        let bbox = Box3d::new(
            [get(b.center_x, "center_x")?, get(b.center_y, "center_y")?, get(b.center_z, "center_z")?],
            [size(b.length, "length")?, size(b.width, "width")?, size(b.height, "height")?],
            get(b.heading, "heading")?,
        );
        let score = o.score.unwrap_or(1.0);
        if !score.is_finite() {
            return Err(bad("non-finite score"));
        }
        out.push(WaymoEvalBox {
            context_name: o.context_name.clone().ok_or_else(|| bad("no context_name"))?,
            timestamp_micros: o.frame_timestamp_micros.ok_or_else(|| bad("no frame_timestamp_micros"))?,
            object_type,
            bbox,
            score: if prediction { score } else { 1.0 },
            num_lidar_points_in_box: label.num_lidar_points_in_box.unwrap_or(0),
            detection_difficulty_level: label.detection_difficulty_level.unwrap_or(0),
        });
    }
    Ok(out)
}

/// `ghostpoint eval waymo`.
pub fn eval_waymo(gt: &Path, pred: &Path, config: Option<&Path>) -> Result<WaymoMetrics> {
    let cfg = match config {
        Some(p) => WaymoConfig::from_json_file(p)?,
        None => WaymoConfig::default(),
    };
    waymo::evaluate(&waymo_boxes(gt, false)?, &waymo_boxes(pred, true)?, &cfg).map_err(Into::into)
}
