//! From accumulated counts to the precision/recall curve and AP, as Waymo's `ToDetectionMetrics`
//! and `ComputeMeanAveragePrecision` do it (in `float`, like the C++):
//!
//! * per cutoff: P = TP / (TP + FP) (0 when there is no prediction), P_H = Σha / (TP + FP),
//!   R = TP / (TP + FN) (0 when there is no GT); precisions below `min_precision` become 0; when
//!   R = 0 the precision (and P_H) is set to 1;
//! * AP: keep, for every distinct recall, its best precision, plus the point (R = 0, P = 1); walk the
//!   recalls from high to low with a running maximum of precision; whenever the gap to the previous
//!   recall exceeds `delta + 1e-6`, insert points every `delta` carrying the running maximum; replace the
//!   precision of the final (R = 0) point by that of the point before it; integrate with trapezoids.
//! * APH: the same with P_H (recall unweighted).
use super::measure::Counts;

/// The curve of one breakdown shard and level.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub precisions: Vec<f32>,
    pub precisions_ha: Vec<f32>,
    pub recalls: Vec<f32>,
}

/// Waymo's `ToDetectionMetrics` curve part.
pub fn curve(counts: &[Counts], min_precision: f32) -> Curve {
    let mut c = Curve { precisions: Vec::new(), precisions_ha: Vec::new(), recalls: Vec::new() };
    for m in counts {
        let tp_fp = m.tps + m.fps;
        let (mut p, mut ph) = if tp_fp <= 0 {
            (0.0f32, 0.0f32)
        } else {
            let p = m.tps as f32 / tp_fp as f32;
            let ph = m.sum_ha / tp_fp as f32;
            (if p < min_precision { 0.0 } else { p }, if ph < min_precision { 0.0 } else { ph })
        };
        let tp_fn = m.tps + m.fns;
        let r = if tp_fn <= 0 { 0.0f32 } else { m.tps as f32 / tp_fn as f32 };
        if r == 0.0 {
            p = 1.0;
            ph = 1.0;
        }
        c.precisions.push(p);
        c.precisions_ha.push(ph);
        c.recalls.push(r);
    }
    c
}

/// Waymo's `ComputeMeanAveragePrecision`.
pub fn mean_average_precision(precisions: &[f32], recalls: &[f32], max_recall_delta: f32) -> f32 {
    if precisions.is_empty() || precisions.len() != recalls.len() {
        return 0.0;
    }
    // Best precision per distinct recall, with the fake (0, 1) point; ascending by recall. Recalls are
    // never NaN (they come from integer counts).
    let mut rp: Vec<(f32, f32)> = vec![(0.0, 1.0)];
    for (&p, &r) in precisions.iter().zip(recalls) {
        match rp.iter_mut().find(|(rr, _)| *rr == r) {
            Some(e) => e.1 = e.1.max(p),
            None => rp.push((r, p.max(0.0))),
        }
    }
    rp.sort_by(|a, b| a.0.total_cmp(&b.0));
    const K_ERROR: f32 = 1e-6;
    let mut pr: Vec<(f32, f32)> = Vec::new(); // (p, r), recall descending
    let mut last_recall = rp[0].0;
    let mut max_precision = 0.0f32;
    for &(r, p) in rp.iter().rev() {
        while last_recall - r > max_recall_delta + K_ERROR {
            last_recall -= max_recall_delta;
            pr.push((max_precision, last_recall));
        }
        max_precision = p.max(max_precision);
        pr.push((max_precision, r));
        last_recall = r;
    }
    let n = pr.len();
    if n >= 2 {
        pr[n - 1].0 = pr[n - 2].0;
    }
    let mut ap = 0.0f32;
    for i in 1..n {
        ap = (ap as f64 + 0.5 * (pr[i - 1].1 - pr[i].1) as f64 * (pr[i - 1].0 + pr[i].0) as f64) as f32;
    }
    ap
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_point_curves() {
        // Perfect detector at every cutoff: R = 1, P = 1 → AP 1.
        assert!((mean_average_precision(&[1.0; 3], &[1.0; 3], 0.05) - 1.0).abs() < 1e-6);
        // R = 1, P = 0.5: the gap 1 → 0 is bridged every 0.05 with the running max 0.5; the final
        // point takes the previous precision → a flat curve at 0.5 → AP 0.5.
        assert!((mean_average_precision(&[0.5], &[1.0], 0.05) - 0.5).abs() < 1e-6);
        // Nothing detected: only the fake point → AP 0.
        assert_eq!(mean_average_precision(&[1.0], &[0.0], 0.05), 0.0);
        assert_eq!(mean_average_precision(&[], &[], 0.05), 0.0);
    }

    #[test]
    fn two_step_curve_by_hand() {
        // (R, P) = (0.5, 1.0) and (1.0, 0.5). Descending walk: (0.5 @ 1.0), bridge 0.95 .. 0.55 at 0.5
        // (9 points), (1.0 @ 0.5) ... the running max jumps to 1 at R = 0.5 and stays 1 down to 0.
        // Area = 0.5 · 0.5 (from 1.0 to 0.5 at P 0.5, trapezoid with the 0.5 step at 0.5→1.0)
        // + 0.5 · 1 (from 0.5 to 0 at P 1) ... with the trapezoid between R = 0.55 (P 0.5) and
        // R = 0.5 (P 1): 0.05 · 0.75. Total = 0.45 · 0.5 + 0.05 · 0.75 + 0.5 · 1 = 0.7625.
        let ap = mean_average_precision(&[1.0, 0.5], &[0.5, 1.0], 0.05);
        assert!((ap - 0.7625).abs() < 1e-5, "{ap}");
    }

    #[test]
    fn curve_rules() {
        let c = curve(
            &[
                Counts { tps: 3, fps: 1, fns: 1, sum_ha: 1.5 },
                Counts { tps: 0, fps: 2, fns: 4, sum_ha: 0.0 },
                Counts { tps: 0, fps: 0, fns: 0, sum_ha: 0.0 },
            ],
            0.0,
        );
        assert_eq!(c.precisions, vec![0.75, 1.0, 1.0]);
        assert_eq!(c.precisions_ha, vec![0.375, 1.0, 1.0]);
        assert_eq!(c.recalls, vec![0.75, 0.0, 0.0]);
    }
}
