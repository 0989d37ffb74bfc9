//! Per-frame detection measurements (TP, FP, FN, Σ heading accuracy) for every breakdown shard,
//! difficulty level and score cutoff, as Waymo's `ComputeDetectionMeasurements` produces them.
//!
//! Waymo re-runs the Hungarian matcher for every cutoff on the predictions with `score ≥ cutoff`.
//! We compute the IoUs once per frame (pairs of the same type only; other pairs have IoU 0 in Waymo
//! too), keep the matchable pairs (IoU ≥ threshold of the prediction's type) as a bipartite graph per
//! shard, and split it into connected components. Raising the cutoff only removes predictions, and a
//! component's present predictions are always its top-k by score, so each component is matched once
//! per distinct k (1×1 components need no solver at all). This yields the same matching as Waymo's
//! full Hungarian up to ties between equal-weight matchings.
//!
//! Float types follow Waymo: IoU and heading accuracy are `float`, matching weights are
//! `round(IoU_f32 · 10⁶)`, and Σ heading accuracy is a `float` summed in prediction order.
use super::config::WaymoConfig;
use super::WaymoEvalBox;
use crate::geom::boxes::Box3d;
use crate::geom::iou::bev_intersection_area;
use crate::geom::matching::{components, sparse_max_weight_matching, Edge};
use std::f64::consts::PI;

/// Counts at one (shard, level, cutoff).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    pub tps: i64,
    pub fps: i64,
    pub fns: i64,
    pub sum_ha: f32,
}

impl Counts {
    /// Waymo's `MergeDetectionMeasurement` (float sum of the heading accuracies).
    pub fn merge(&mut self, o: &Counts) {
        self.tps += o.tps;
        self.fps += o.fps;
        self.fns += o.fns;
        self.sum_ha += o.sum_ha;
    }
}

/// Waymo's `ComputeIoU` for `TYPE_3D` boxes, as a float.
pub fn waymo_iou_3d(a: &Box3d, b: &Box3d) -> f32 {
    const MIN_DIM: f64 = 1e-2;
    const MAX_DIM: f64 = 1e6;
    if a.size.iter().chain(&b.size).any(|d| *d >= MAX_DIM || *d <= MIN_DIM) {
        return 0.0;
    }
    let lo = (a.center[2] - a.size[2] * 0.5).max(b.center[2] - b.size[2] * 0.5);
    let hi = (a.center[2] + a.size[2] * 0.5).min(b.center[2] + b.size[2] * 0.5);
    if lo > hi {
        return 0.0;
    }
    let inter = bev_intersection_area(a, b) * (hi - lo);
    let union = a.size[0] * a.size[1] * a.size[2] + b.size[0] * b.size[1] * b.size[2] - inter;
    if union <= 1e-6 {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0) as f32
}

/// Waymo's `NormalizeAngle`: wrap to [−π, π) with its `PositiveModulo` arithmetic.
fn normalize_angle(rad: f64) -> f64 {
    let (x, y) = (rad + PI, 2.0 * PI);
    let truncated = (x * (1.0 / y)).trunc();
    let modulo = x - truncated * y;
    let shifted = y + modulo;
    let m = if modulo >= 0.0 {
        modulo
    } else if shifted >= y {
        0.0
    } else {
        shifted
    };
    m - PI
}

/// Waymo's `ComputeHeadingAccuracy`: 1 − |Δheading| / π with Δ wrapped to [0, π], as a float.
pub fn heading_accuracy(pred_heading: f64, gt_heading: f64) -> f32 {
    let p = normalize_angle(pred_heading) as f32;
    let g = normalize_angle(gt_heading) as f32;
    let mut diff = (p - g).abs();
    if diff as f64 > PI {
        diff = (2.0 * PI - diff as f64) as f32;
    }
    (1.0 - diff as f64 / PI).clamp(0.0, 1.0) as f32
}

/// A ground truth box ready for evaluation: its difficulty level resolved (1 or 2).
pub struct GtRef<'a> {
    pub obj: &'a WaymoEvalBox,
    pub level: u8,
}

/// The (generator, shard) subsets in output order.
pub fn subsets(cfg: &WaymoConfig) -> Vec<(super::config::Generator, usize)> {
    cfg.breakdowns.iter().flat_map(|g| (0..g.num_shards()).map(move |s| (*g, s))).collect()
}

/// A matchable pair: indices into the frame's prediction and GT lists, weight, heading accuracy.
struct Pair {
    p: usize,
    g: usize,
    w: i64,
    ha: f32,
}

/// All measurements of one frame: index `((subset · levels) + level) · cutoffs + cutoff`.
pub fn measure_frame(gts: &[GtRef], preds: &[&WaymoEvalBox], cfg: &WaymoConfig) -> Vec<Counts> {
    let nc = cfg.score_cutoffs.len();
    let nl = cfg.levels.len();
    let subs = subsets(cfg);
    let mut out = vec![Counts::default(); subs.len() * nl * nc];
    // Matchable pairs of the frame, computed once.
    let mut pairs: Vec<Pair> = Vec::new();
    for (pi, p) in preds.iter().enumerate() {
        let t = p.object_type as usize;
        if t == 0 {
            continue;
        }
        for (gi, g) in gts.iter().enumerate() {
            if g.obj.object_type != p.object_type {
                continue;
            }
            let iou = waymo_iou_3d(&p.bbox, &g.obj.bbox);
            if iou < cfg.iou_thresholds[t] {
                continue;
            }
            let w = (iou * 1_000_000.0f32).round() as i64;
            pairs.push(Pair { p: pi, g: gi, w, ha: heading_accuracy(p.bbox.yaw, g.obj.bbox.yaw) });
        }
    }
    for (si, (gen, shard)) in subs.iter().enumerate() {
        let ps: Vec<usize> =
            (0..preds.len()).filter(|&i| gen.shard(preds[i].object_type, preds[i].bbox.center) == Some(*shard)).collect();
        let gs: Vec<usize> =
            (0..gts.len()).filter(|&i| gen.shard(gts[i].obj.object_type, gts[i].obj.bbox.center) == Some(*shard)).collect();
        if ps.is_empty() && gs.is_empty() {
            continue;
        }
        let local_p = |i: usize| ps.binary_search(&i).ok();
        let local_g = |i: usize| gs.binary_search(&i).ok();
        // Edges of this shard (local indices) and their heading accuracies.
        let mut edges: Vec<Edge> = Vec::new();
        let mut ha_of: std::collections::HashMap<(usize, usize), f32> = std::collections::HashMap::new();
        for pr in &pairs {
            if let (Some(a), Some(b)) = (local_p(pr.p), local_g(pr.g)) {
                edges.push((a, b, pr.w));
                ha_of.insert((a, b), pr.ha);
            }
        }
        // Components with their predictions sorted by score (descending) and a per-k matching cache.
        struct Comp {
            preds: Vec<usize>,
            edges: Vec<Edge>,
            cache: Vec<Option<Vec<(usize, usize)>>>,
        }
        let mut comps: Vec<Comp> = components(ps.len(), gs.len(), &edges)
            .into_iter()
            .map(|(rs, _)| {
                let mut sorted = rs.clone();
                sorted.sort_by(|a, b| preds[ps[*b]].score.total_cmp(&preds[ps[*a]].score));
                let ce: Vec<Edge> = edges.iter().filter(|e| rs.binary_search(&e.0).is_ok()).copied().collect();
                let n = sorted.len();
                Comp { preds: sorted, edges: ce, cache: vec![None; n + 1] }
            })
            .collect();
        let mut pred_match: Vec<Option<usize>> = vec![None; ps.len()];
        let mut gt_matched: Vec<bool> = vec![false; gs.len()];
        for (ci, &cutoff) in cfg.score_cutoffs.iter().enumerate() {
            pred_match.iter_mut().for_each(|m| *m = None);
            gt_matched.iter_mut().for_each(|m| *m = false);
            for comp in comps.iter_mut() {
                let k = comp.preds.iter().filter(|&&p| preds[ps[p]].score >= cutoff).count();
                if comp.cache[k].is_none() {
                    let present = &comp.preds[..k];
                    let pairs_k: Vec<(usize, usize)> = if k == 0 {
                        Vec::new()
                    } else if comp.preds.len() == 1 && comp.edges.len() == 1 {
                        vec![(comp.edges[0].0, comp.edges[0].1)]
                    } else {
                        let sub: Vec<Edge> = comp.edges.iter().filter(|e| present.contains(&e.0)).copied().collect();
                        sparse_max_weight_matching(ps.len(), gs.len(), &sub)
                            .into_iter()
                            .enumerate()
                            .filter_map(|(r, c)| c.map(|c| (r, c)))
                            .collect()
                    };
                    comp.cache[k] = Some(pairs_k);
                }
                for &(r, c) in comp.cache[k].as_deref().unwrap_or(&[]) {
                    pred_match[r] = Some(c);
                    gt_matched[c] = true;
                }
            }
            // TP / FP in prediction order (this is also the order Waymo sums heading accuracy in).
            let mut tps = 0i64;
            let mut fps = 0i64;
            let mut sum_ha = 0.0f32;
            for (lp, &p) in ps.iter().enumerate() {
                if preds[p].score < cutoff {
                    continue;
                }
                match pred_match[lp] {
                    Some(lg) => {
                        let ha = ha_of.get(&(lp, lg)).copied().unwrap_or(0.0);
                        if ha <= cfg.min_heading_accuracy {
                            continue;
                        }
                        sum_ha += ha;
                        tps += 1;
                    }
                    None => fps += 1,
                }
            }
            for (li, level) in cfg.levels.iter().enumerate() {
                let fns =
                    gs.iter().enumerate().filter(|(lg, g)| !gt_matched[*lg] && gts[**g].level <= *level as u8).count() as i64;
                out[(si * nl + li) * nc + ci] = Counts { tps, fps, fns, sum_ha };
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waymo_iou_guards() {
        let a = Box3d::new([0.0, 0.0, 0.0], [4.0, 2.0, 2.0], 0.3);
        assert!((waymo_iou_3d(&a, &a) - 1.0).abs() < 1e-6);
        let tiny = Box3d::new([0.0, 0.0, 0.0], [4.0, 0.005, 2.0], 0.3);
        assert_eq!(waymo_iou_3d(&a, &tiny), 0.0);
        let above = Box3d::new([0.0, 0.0, 2.0], [4.0, 2.0, 2.0], 0.3);
        assert_eq!(waymo_iou_3d(&a, &above), 0.0);
        // Half the length overlapping: 4 / (8 + 8 - 4) in BEV, full height.
        let b = Box3d::new([2.0, 0.0, 0.0], [4.0, 2.0, 2.0], 0.0);
        let c = Box3d::new([0.0, 0.0, 0.0], [4.0, 2.0, 2.0], 0.0);
        assert!((waymo_iou_3d(&b, &c) - 1.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn heading_accuracy_wraps() {
        assert_eq!(heading_accuracy(0.3, 0.3), 1.0);
        assert!(heading_accuracy(0.0, PI).abs() < 1e-6);
        assert!((heading_accuracy(3.0, -3.0) - (1.0 - (2.0 * PI - 6.0) / PI) as f32).abs() < 1e-6);
        assert!((heading_accuracy(0.0, PI / 2.0) - 0.5).abs() < 1e-6);
        assert!((heading_accuracy(7.0, 7.0 - 2.0 * PI) - 1.0).abs() < 1e-5);
        assert!((normalize_angle(PI) + PI).abs() < 1e-12);
        assert!((normalize_angle(-PI) + PI).abs() < 1e-12);
    }
}
