//! The Waymo Open Dataset 3-D detection metric (AP and heading-weighted APH) with the default
//! configuration of Waymo's `compute_detection_metrics_main` ([`WaymoConfig::default`]), reproduced
//! from `detection_metrics.cc`, `metrics_utils.cc`, `matcher.cc`, `iou.cc` and
//! `breakdown_generator.cc`:
//!
//! * Ground truth with `num_lidar_points_in_box ≤ 0` is dropped. An unset difficulty (0) becomes
//!   LEVEL_2 with ≤ 5 points and LEVEL_1 otherwise; annotator-set levels are kept.
//! * Frames are keyed by (context name, timestamp); a frame present on either side is evaluated.
//! * Per frame, breakdown shard and score cutoff: the predictions of the shard with score ≥ cutoff
//!   are matched to the shard's GT by Hungarian matching on quantised 3-D IoU (pairs below the
//!   threshold of the prediction's type cannot match); see [`measure`].
//! * TP = matched prediction (adds its heading accuracy), FP = unmatched prediction (no NLZ
//!   handling: `overlap_with_nlz` is taken as false), FN = unmatched GT whose level ≤ the evaluated
//!   level. So LEVEL_2 counts every GT, and at LEVEL_1 a prediction matched to a LEVEL_2 GT still
//!   counts as a TP.
//! * Counts are summed over frames and turned into AP / APH per shard and level ([`ap`]).
//! * Breakdowns: OBJECT_TYPE (vehicle, pedestrian, sign, cyclist) and RANGE. The RANGE shard of an
//!   object is decided by the **3-D** distance of its box centre from the origin (Waymo's
//!   `BreakdownGeneratorRange` uses `sqrt(x² + y² + z²)`), with [0, 30), [30, 50), [50, ∞) per type.
//!   Predictions are sharded by their own centre exactly like GT (RANGE is not a "ground-truth-only"
//!   breakdown in Waymo), so a prediction only matches GT of the same range shard.
//!
//! Waymo does not rescale scores; OpenPCDet's wrapper applies a sigmoid when a score exceeds 1, which
//! we do not do (give calibrated scores). Boxes are expected in the vehicle frame, as Waymo's files
//! store them.
pub mod ap;
pub mod config;
pub mod measure;
pub mod report;

pub use config::{Generator, Level, WaymoConfig};
pub use report::{BreakdownMetrics, WaymoMetrics};

use crate::data::classes::WaymoType;
use crate::error::{Error, Result};
use crate::geom::boxes::Box3d;
use measure::{measure_frame, Counts, GtRef};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// One object (ground truth or prediction) of the Waymo evaluation. `bbox.size = [length, width,
/// height]`, `bbox.yaw` = heading, vehicle frame.
#[derive(Debug, Clone, PartialEq)]
pub struct WaymoEvalBox {
    pub context_name: String,
    pub timestamp_micros: i64,
    pub object_type: WaymoType,
    pub bbox: Box3d,
    /// Prediction confidence; ground truth uses 1.
    pub score: f32,
    /// Ground truth only (predictions: any value).
    pub num_lidar_points_in_box: i32,
    /// 0 unset, 1 LEVEL_1, 2 LEVEL_2 (ground truth only).
    pub detection_difficulty_level: i32,
}

/// Frames in Waymo's order: its key string is `context_name + "_" + camera_name`, and an unset
/// camera name prints as `0`.
type FrameKey = (String, i64);

fn frame_key(b: &WaymoEvalBox) -> FrameKey {
    (format!("{}_0", b.context_name), b.timestamp_micros)
}

fn check_box(b: &WaymoEvalBox, what: &str, i: usize) -> Result<()> {
    let finite = b.bbox.center.iter().chain(&b.bbox.size).all(|v| v.is_finite()) && b.bbox.yaw.is_finite() && b.score.is_finite();
    if !finite {
        return Err(Error::data(
            what,
            format!("object {i} (context {:?}, timestamp {}): non-finite box or score", b.context_name, b.timestamp_micros),
        ));
    }
    Ok(())
}

/// Compute the metrics. `gt` and `preds` hold the objects of all frames (any order).
pub fn evaluate(gt: &[WaymoEvalBox], preds: &[WaymoEvalBox], cfg: &WaymoConfig) -> Result<WaymoMetrics> {
    cfg.validate()?;
    let mut frames: BTreeMap<FrameKey, (Vec<GtRef>, Vec<&WaymoEvalBox>)> = BTreeMap::new();
    for (i, g) in gt.iter().enumerate() {
        check_box(g, "ground truth", i)?;
        if g.num_lidar_points_in_box <= 0 {
            continue;
        }
        let level = match g.detection_difficulty_level {
            0 => {
                if g.num_lidar_points_in_box <= 5 {
                    2
                } else {
                    1
                }
            }
            1 => 1,
            2 => 2,
            l => {
                return Err(Error::data(
                    "ground truth",
                    format!(
                        "object {i} (context {:?}, timestamp {}): detection_difficulty_level {l} is not 0, 1 or 2",
                        g.context_name, g.timestamp_micros
                    ),
                ))
            }
        };
        frames.entry(frame_key(g)).or_default().0.push(GtRef { obj: g, level });
    }
    for (i, p) in preds.iter().enumerate() {
        check_box(p, "predictions", i)?;
        frames.entry(frame_key(p)).or_default().1.push(p);
    }
    let nc = cfg.score_cutoffs.len();
    let nl = cfg.levels.len();
    let n_sub = measure::subsets(cfg).len();
    let mut total = vec![Counts::default(); n_sub * nl * nc];
    // Frames are measured in parallel, in batches, and merged in key order so that the float sums
    // of heading accuracy are added in Waymo's order.
    let frame_list: Vec<&(Vec<GtRef>, Vec<&WaymoEvalBox>)> = frames.values().collect();
    for batch in frame_list.chunks(256) {
        let measured: Vec<Vec<Counts>> = batch.par_iter().map(|(g, p)| measure_frame(g, p, cfg)).collect();
        for m in &measured {
            for (t, c) in total.iter_mut().zip(m) {
                t.merge(c);
            }
        }
    }
    let names = cfg.breakdown_names();
    let subs = measure::subsets(cfg);
    let mut breakdowns = Vec::with_capacity(names.len());
    for (si, (gen, shard)) in subs.iter().enumerate() {
        for (li, level) in cfg.levels.iter().enumerate() {
            let counts = &total[(si * nl + li) * nc..(si * nl + li + 1) * nc];
            let c = ap::curve(counts, cfg.min_precision);
            let map = ap::mean_average_precision(&c.precisions, &c.recalls, cfg.desired_recall_delta);
            let maph = ap::mean_average_precision(&c.precisions_ha, &c.recalls, cfg.desired_recall_delta);
            breakdowns.push(BreakdownMetrics {
                name: names[si * nl + li].clone(),
                generator: *gen,
                shard: *shard,
                level: *level,
                map,
                maph,
                score_cutoffs: cfg.score_cutoffs.clone(),
                precisions: c.precisions,
                precisions_ha: c.precisions_ha,
                recalls: c.recalls,
                tps: counts.iter().map(|c| c.tps).collect(),
                fps: counts.iter().map(|c| c.fps).collect(),
                fns: counts.iter().map(|c| c.fns).collect(),
            });
        }
    }
    Ok(WaymoMetrics { breakdowns, num_frames: frames.len() })
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod waymo_tests;
