//! `ghostpoint eval nuscenes|waymo|lidarseg|panoptic`: the official detection and segmentation
//! metrics on any submission. nuScenes ground truth comes from a dataroot's tables (our loader); Waymo
//! ground truth and predictions are `Objects` files.
use crate::data::classes::WaymoType;
use crate::data::nuscenes::db::NuScenesDb;
use crate::data::waymo::objects::read_objects;
use crate::error::{Error, Result};
// Re-exported: callers of the library found it here before it moved to ghostpoint-eval.
pub use crate::eval::nuscenes::ground_truth::nuscenes_ground_truth;
use crate::eval::nuscenes::{self as nus, DetectionConfig};
use crate::eval::seg;
use crate::eval::waymo::{self, WaymoConfig, WaymoEvalBox, WaymoMetrics};
use crate::geom::boxes::Box3d;
use std::path::Path;

/// The file `eval nuscenes --matches` writes into its output directory.
pub const SAMPLE_MATCHES: &str = "sample_matches.json.gz";

/// A breakdown of `eval nuscenes` beside the overall metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Breakdown {
    /// AP per ground-truth visibility level (`metrics_by_visibility.json`; see
    /// [`nus::metrics::evaluate_by_visibility`] for how matches across buckets count).
    Visibility,
}

/// `ghostpoint eval nuscenes`: writes metrics_summary.json and metrics_details.json into `out_dir`
/// (and `metrics_by_visibility.json` with `by`; with `matches`, `sample_matches.json.gz`: the
/// per-sample matching outcomes a bootstrap resamples, [`nus::bootstrap::MatchSets`]).
#[allow(clippy::too_many_arguments)]
pub fn eval_nuscenes(
    dataroot: &Path,
    version: &str,
    split: &str,
    results: &Path,
    config: Option<&Path>,
    out_dir: &Path,
    by: Option<Breakdown>,
    matches: bool,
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
    if matches {
        use nus::bootstrap::{visibility_set, write_sets, MatchSets, SampleMatches};
        let mut sets = MatchSets::new();
        sets.insert("all".into(), SampleMatches::new(&gt, &sub, &cfg, &|_| true)?);
        if by == Some(Breakdown::Visibility) {
            for (token, _) in nus::metrics::VISIBILITY_LEVELS {
                sets.insert(visibility_set(token), SampleMatches::new(&gt, &sub, &cfg, &move |b| b.visibility == Some(token))?);
            }
        }
        write_sets(&out_dir.join(SAMPLE_MATCHES), &sets)?;
    }
    Ok(ev)
}

/// `ghostpoint eval lidarseg`: `OUT/lidarseg_metrics.json` ([`seg::output`]).
pub fn eval_lidarseg(dataroot: &Path, version: &str, split: &str, predictions: &Path, out: &Path) -> Result<seg::lidarseg::LidarsegMetrics> {
    let db = NuScenesDb::load(dataroot, version)?;
    let (m, keyframes) = seg::files::evaluate_lidarseg(&db, split, predictions)?;
    seg::output::write_lidarseg(out, &m, &seg::output::SegMeta::new(dataroot, version, split, keyframes, None))?;
    Ok(m)
}

/// `ghostpoint eval panoptic`: `OUT/panoptic_metrics.json` ([`seg::output`]).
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
    seg::output::write_panoptic(out, &m, &seg::output::SegMeta::new(dataroot, version, split, keyframes, Some(min_inst_points)))?;
    Ok(m)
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
