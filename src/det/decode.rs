//! Decoding (spec B8, OpenPCDet path): per task group sigmoid heatmaps → (optional 3×3 max-pool
//! peaks) → top-K over classes × cells → boxes `x = (ix + Δx)·cell + x_min`, `z`, `exp` sizes,
//! `atan2(sin, cos)`, velocity → score threshold and post-centre range → NMS within the group →
//! concatenation of the groups.
use crate::data::scan::BoxLabel;
use crate::det::config::{DetectorConfig, NmsKind};
use crate::det::model::DetectorOutput;
use crate::error::Result;
use crate::geom::boxes::Box3d;
use crate::geom::nms::{circle_nms, rotated_nms};
use tch::Kind;

/// One detected box in the input (LiDAR / view) frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detection {
    pub bbox: Box3d,
    pub label: BoxLabel,
    pub score: f32,
}

/// Decode a batch: one list of detections per sample, highest score first within each group.
pub fn decode(out: &DetectorOutput, cfg: &DetectorConfig) -> Result<Vec<Vec<Detection>>> {
    let grid = cfg.grid();
    let d = &cfg.decode;
    let b = out.groups[0].heatmap.size()[0] as usize;
    let mut result: Vec<Vec<Detection>> = vec![Vec::new(); b];
    for (gi, (go, group)) in out.groups.iter().zip(&cfg.head.groups).enumerate() {
        let heat = go.heatmap.detach().to_kind(Kind::Float).sigmoid();
        let heat = if d.max_pool_peaks {
            let pooled = heat.max_pool2d([3, 3], [1, 1], [1, 1], [1, 1], false);
            &heat * heat.eq_tensor(&pooled).to_kind(Kind::Float)
        } else {
            heat
        };
        let (nc, h, w) = (heat.size()[1], heat.size()[2], heat.size()[3]);
        let k = (d.top_k as i64).min(nc * h * w);
        let (scores, idx) = heat.view([b as i64, -1]).topk(k, 1, true, true);
        let cell = idx.remainder(h * w);
        let class = idx.floor_divide_scalar(h * w);
        let reg = go.regression.detach().to_kind(Kind::Float);
        let code = reg.size()[1];
        let gathered = reg.view([b as i64, code, -1]).gather(2, &cell.unsqueeze(1).expand([b as i64, code, k], false), false); // [B, code, K]
        let scores = Vec::<f32>::try_from(scores.flatten(0, -1).to_device(tch::Device::Cpu))?;
        let cell = Vec::<i64>::try_from(cell.flatten(0, -1).to_device(tch::Device::Cpu))?;
        let class = Vec::<i64>::try_from(class.flatten(0, -1).to_device(tch::Device::Cpu))?;
        let regv = Vec::<f32>::try_from(gathered.permute([0, 2, 1]).contiguous().flatten(0, -1).to_device(tch::Device::Cpu))?;
        let code = code as usize;
        let k = k as usize;
        for (bi, res) in result.iter_mut().enumerate() {
            let mut boxes = Vec::new();
            let mut sc = Vec::new();
            let mut labels = Vec::new();
            for j in 0..k {
                let q = bi * k + j;
                let s = scores[q];
                if (s as f64) <= d.score_threshold {
                    continue;
                }
                let r = &regv[q * code..(q + 1) * code];
                let (iy, ix) = (cell[q] / w, cell[q] % w);
                let x = (ix as f64 + r[0] as f64) * grid.cell + grid.min[0];
                let y = (iy as f64 + r[1] as f64) * grid.cell + grid.min[1];
                let z = r[2] as f64;
                let pr = &d.post_center_range;
                if x < pr[0] || y < pr[1] || z < pr[2] || x > pr[3] || y > pr[4] || z > pr[5] {
                    continue;
                }
                // Sizes are clamped to exp(±10) so that an untrained head cannot produce inf/0 boxes.
                let size = [r[3], r[4], r[5]].map(|v| (v as f64).clamp(-10.0, 10.0).exp());
                let yaw = (r[6] as f64).atan2(r[7] as f64);
                let mut bx = Box3d::new([x, y, z], size, yaw);
                bx.velocity = if code >= 10 { [r[8] as f64, r[9] as f64] } else { [0.0, 0.0] };
                if !(bx.center.iter().chain(&bx.size).all(|v| v.is_finite()) && yaw.is_finite() && s.is_finite()) {
                    continue;
                }
                boxes.push(bx);
                sc.push(s);
                labels.push(group.classes[class[q] as usize].0);
            }
            let keep: Vec<usize> = match &d.nms {
                NmsKind::Rotated(n) => rotated_nms(&boxes, &sc, n)?,
                NmsKind::Circle { min_radius, post_max } => {
                    let centres: Vec<[f64; 2]> = boxes.iter().map(|b| [b.center[0], b.center[1]]).collect();
                    circle_nms(&centres, &sc, min_radius[gi], *post_max)?
                }
                NmsKind::None => (0..boxes.len()).collect(),
            };
            res.extend(keep.into_iter().map(|i| Detection { bbox: boxes[i], label: labels[i], score: sc[i] }));
        }
    }
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::classes::DetClass;
    use crate::det::config::DetectorConfig;
    use crate::det::model::GroupOutput;
    use crate::det::targets::assign;
    use tch::Tensor;

    /// Targets → perfect head outputs → decode recovers the boxes (offsets, z, sizes, yaw, velocity).
    #[test]
    fn decoding_perfect_outputs_recovers_the_boxes() {
        let mut cfg = DetectorConfig::tiny();
        cfg.decode.nms = NmsKind::Rotated(Default::default());
        let grid = cfg.grid();
        let mut car = Box3d::new([10.37, -4.11, -0.6], [4.6, 1.9, 1.7], 2.5);
        car.velocity = [1.5, -0.5];
        let mut ped = Box3d::new([-20.1, 30.3, -0.9], [0.7, 0.6, 1.8], -1.0);
        ped.velocity = [0.3, 0.2];
        let boxes = [(car, BoxLabel::NuScenes(DetClass::Car)), (ped, BoxLabel::NuScenes(DetClass::Pedestrian))];
        let h = &cfg.head;
        let t = assign(&boxes, &h.groups, &grid, h.gaussian_overlap, h.min_radius, h.max_objs);
        let (hh, ww) = (grid.height as i64, grid.width as i64);
        let groups = t
            .iter()
            .zip(&h.groups)
            .map(|(gt, g)| {
                let nc = g.classes.len() as i64;
                // Heatmap logits: logit of the target, clamped (peaks exactly at the centres).
                let hm = Tensor::from_slice(&gt.heatmap).view([1, nc, hh, ww]).clamp(1e-6, 1.0 - 1e-6);
                let one_minus: Tensor = 1.0 - &hm;
                let logits = (&hm / one_minus).log();
                let mut reg = vec![0f32; 10 * (hh * ww) as usize];
                for (i, r) in gt.index.iter().zip(&gt.regression) {
                    for c in 0..10 {
                        reg[c * (hh * ww) as usize + *i as usize] = r[c];
                    }
                }
                GroupOutput { heatmap: logits, regression: Tensor::from_slice(&reg).view([1, 10, hh, ww]) }
            })
            .collect();
        let out = DetectorOutput { groups, t_encoder: 0.0, t_bev_head: 0.0 };
        let dets = decode(&out, &cfg).unwrap();
        assert_eq!(dets.len(), 1);
        // Gaussian shoulders near a peak score below the peak and overlap it: NMS keeps the peak.
        let best =
            |l: BoxLabel| dets[0].iter().filter(|d| d.label == l).max_by(|a, b| a.score.total_cmp(&b.score)).cloned().unwrap();
        for (b, l) in boxes {
            let d = best(l);
            assert!((d.score - 1.0).abs() < 1e-4, "{d:?}");
            for a in 0..3 {
                assert!((d.bbox.center[a] - b.center[a]).abs() < 1e-4, "{d:?} vs {b:?}");
                assert!((d.bbox.size[a] - b.size[a]).abs() < 1e-4);
            }
            assert!(crate::geom::transform::wrap_angle(d.bbox.yaw - b.yaw).abs() < 1e-5);
            assert!((d.bbox.velocity[0] - b.velocity[0]).abs() < 1e-5 && (d.bbox.velocity[1] - b.velocity[1]).abs() < 1e-5);
        }
    }
}
