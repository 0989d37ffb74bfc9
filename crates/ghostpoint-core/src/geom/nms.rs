//! Non-maximum suppression for BEV detections.
//!
//! * [`rotated_nms`]: greedy NMS on rotated BEV IoU as OpenPCDet's `class_agnostic_nms` does: sort by
//!   score (descending), keep the top `pre_max` candidates, walk them in order and drop every later box
//!   whose BEV IoU with a kept box is **greater than** the threshold, then keep the first `post_max`.
//! * [`circle_nms`]: CenterPoint's circle NMS: greedy by score, suppress a later centre when its
//!   **squared** xy distance to a kept centre is `<= min_radius` (CenterPoint compares the configured
//!   `min_radius` with the squared distance, so `min_radius = 4` means a 2 m radius), then keep the
//!   first `post_max`.
//!
//! Ties in score are broken by the lower index first (a stable sort); the reference implementations
//! leave tie order to `torch.topk` / `numpy.argsort` and do not define it.
use crate::error::{Error, Result};
use crate::geom::boxes::Box3d;
use crate::geom::iou::bev_iou;

/// Settings of greedy rotated NMS. The defaults are OpenPCDet's nuScenes CenterPoint values.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NmsConfig {
    /// Suppress boxes whose BEV IoU with a kept box exceeds this (`NMS_THRESH`).
    pub iou_threshold: f64,
    /// Candidates considered after the score sort (`NMS_PRE_MAXSIZE`).
    pub pre_max: usize,
    /// Boxes kept at most (`NMS_POST_MAXSIZE`).
    pub post_max: usize,
}

impl Default for NmsConfig {
    fn default() -> Self {
        NmsConfig { iou_threshold: 0.2, pre_max: 1000, post_max: 83 }
    }
}

impl NmsConfig {
    /// OpenPCDet's Waymo CenterPoint values (IoU 0.7, pre 4096, post 500).
    pub fn waymo() -> Self {
        NmsConfig { iou_threshold: 0.7, pre_max: 4096, post_max: 500 }
    }
}

/// Indices sorted by descending score (stable: equal scores keep index order). Rejects NaN scores.
fn sort_by_score(scores: &[f32]) -> Result<Vec<usize>> {
    if let Some(i) = scores.iter().position(|s| s.is_nan()) {
        return Err(Error::runtime(format!("nms: score {i} is NaN")));
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    Ok(order)
}

/// Greedy rotated-BEV-IoU NMS. Returns the kept indices into `boxes`, highest score first.
pub fn rotated_nms(boxes: &[Box3d], scores: &[f32], cfg: &NmsConfig) -> Result<Vec<usize>> {
    if boxes.len() != scores.len() {
        return Err(Error::runtime(format!("nms: {} boxes but {} scores", boxes.len(), scores.len())));
    }
    let mut order = sort_by_score(scores)?;
    order.truncate(cfg.pre_max);
    let mut keep: Vec<usize> = Vec::new();
    let mut suppressed = vec![false; order.len()];
    for i in 0..order.len() {
        if suppressed[i] {
            continue;
        }
        let bi = &boxes[order[i]];
        keep.push(order[i]);
        for j in (i + 1)..order.len() {
            if !suppressed[j] && bev_iou(bi, &boxes[order[j]]) > cfg.iou_threshold {
                suppressed[j] = true;
            }
        }
    }
    keep.truncate(cfg.post_max);
    Ok(keep)
}

/// CenterPoint circle NMS on BEV centres. `min_radius` is compared with the **squared** distance.
/// Returns the kept indices, highest score first.
pub fn circle_nms(centers: &[[f64; 2]], scores: &[f32], min_radius: f64, post_max: usize) -> Result<Vec<usize>> {
    if centers.len() != scores.len() {
        return Err(Error::runtime(format!("circle nms: {} centres but {} scores", centers.len(), scores.len())));
    }
    let order = sort_by_score(scores)?;
    let mut suppressed = vec![false; centers.len()];
    let mut keep = Vec::new();
    for (k, &i) in order.iter().enumerate() {
        if suppressed[i] {
            continue;
        }
        keep.push(i);
        for &j in &order[k + 1..] {
            if suppressed[j] {
                continue;
            }
            let dx = centers[i][0] - centers[j][0];
            let dy = centers[i][1] - centers[j][1];
            if dx * dx + dy * dy <= min_radius {
                suppressed[j] = true;
            }
        }
    }
    keep.truncate(post_max);
    Ok(keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(x: f64, y: f64, yaw: f64) -> Box3d {
        Box3d::new([x, y, 0.0], [4.0, 2.0, 1.5], yaw)
    }

    #[test]
    fn rotated_nms_suppresses_overlaps_only() {
        // 0 and 1 overlap heavily (IoU 0.6), 2 overlaps 0 a little (IoU 1/7 < 0.2), 3 is far.
        let boxes = [bx(0.0, 0.0, 0.0), bx(1.0, 0.0, 0.0), bx(0.0, 1.5, 0.0), bx(20.0, 0.0, 0.3)];
        let scores = [0.9, 0.95, 0.5, 0.1];
        let keep = rotated_nms(&boxes, &scores, &NmsConfig::default()).unwrap();
        // 1 is the best; 0 overlaps it (IoU 0.6) → dropped; 2 vs 1: IoU (3*0.5)/(16-1.5) ≈ 0.10 → kept.
        assert_eq!(keep, vec![1, 2, 3]);
        // Box 0 has IoU 0.6 with box 1: a threshold just above it keeps box 0.
        let c = NmsConfig { iou_threshold: 0.6 + 1e-9, ..NmsConfig::default() };
        assert_eq!(rotated_nms(&boxes, &scores, &c).unwrap(), vec![1, 0, 2, 3]);
        // pre_max drops the low-score candidates before suppression, post_max caps the output.
        let c = NmsConfig { pre_max: 2, ..NmsConfig::default() };
        assert_eq!(rotated_nms(&boxes, &scores, &c).unwrap(), vec![1]);
        let c = NmsConfig { post_max: 2, ..NmsConfig::default() };
        assert_eq!(rotated_nms(&boxes, &scores, &c).unwrap(), vec![1, 2]);
        assert!(rotated_nms(&boxes, &[0.1, f32::NAN, 0.2, 0.3], &NmsConfig::default()).is_err());
        assert!(rotated_nms(&boxes, &[0.1], &NmsConfig::default()).is_err());
        assert!(rotated_nms(&[], &[], &NmsConfig::default()).unwrap().is_empty());
    }

    #[test]
    fn rotated_nms_sees_rotation() {
        // Same centre, crossed orientation: BEV IoU = 4/(8+8-4) = 1/3 > 0.2 → suppressed.
        let boxes = [bx(0.0, 0.0, 0.0), bx(0.0, 0.0, std::f64::consts::FRAC_PI_2)];
        assert_eq!(rotated_nms(&boxes, &[0.8, 0.7], &NmsConfig::default()).unwrap(), vec![0]);
        let c = NmsConfig { iou_threshold: 0.34, ..NmsConfig::default() };
        assert_eq!(rotated_nms(&boxes, &[0.8, 0.7], &c).unwrap(), vec![0, 1]);
    }

    #[test]
    fn circle_nms_compares_squared_distance() {
        // Distances from centre 0: 1.9 m (squared 3.61), 2.0 m (squared 4.0), 2.1 m (squared 4.41).
        let centers = [[0.0, 0.0], [1.9, 0.0], [0.0, 2.0], [-2.1, 0.0]];
        let scores = [0.9, 0.8, 0.7, 0.6];
        // min_radius = 4 (a 2 m radius): 1 and 2 (boundary, <=) are suppressed, 3 survives.
        assert_eq!(circle_nms(&centers, &scores, 4.0, 83).unwrap(), vec![0, 3]);
        // min_radius = 2 is a 1.41 m radius: no two centres are that close, all are kept (a
        // comparison with the plain distance would have suppressed 1, 2 and 3).
        assert_eq!(circle_nms(&centers, &scores, 2.0, 83).unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(circle_nms(&centers, &scores, 2.0, 2).unwrap(), vec![0, 1]);
        // Suppressed boxes do not suppress others: chain 0 - 1 - 2 at 1.5 m steps with radius 1.6 m.
        let chain = [[0.0, 0.0], [1.5, 0.0], [3.0, 0.0]];
        assert_eq!(circle_nms(&chain, &[0.9, 0.8, 0.7], 1.6 * 1.6, 83).unwrap(), vec![0, 2]);
    }
}
