//! CenterPoint's losses (spec B7): the CornerNet/CenterNet focal loss on the heatmaps (α = 2, β = 4,
//! positives are the cells where the target is exactly 1) and the masked L1 regression at the object
//! centres, weighted per code dimension and normalised by the number of objects.
use crate::det::config::HeadConfig;
use crate::det::model::DetectorOutput;
use crate::det::targets::GroupTargets;
use crate::error::{Error, Result};
use crate::nn::span;
use tch::{Device, Kind, Tensor};

/// One group's targets for a batch, on the device.
#[derive(Debug)]
pub struct GroupBatch {
    /// `[B, n_cls, H, W]`.
    pub heatmap: Tensor,
    /// `[B, M]` int64 flat centre cells.
    pub index: Tensor,
    /// `[B, M]` float 1 for real objects.
    pub mask: Tensor,
    /// `[B, M, code]` (NaN where unknown, e.g. velocity).
    pub regression: Tensor,
}

/// Stack per-sample targets (`targets[b][group]`, borrowed from the prepared samples) into batch tensors.
pub fn collate_targets(
    targets: &[&[GroupTargets]],
    cfg: &HeadConfig,
    height: usize,
    width: usize,
    device: Device,
) -> Result<Vec<GroupBatch>> {
    let code = cfg.code_size();
    let b = targets.len();
    (0..cfg.groups.len())
        .map(|g| {
            let nc = cfg.groups[g].classes.len();
            let m = targets.iter().map(|t| t[g].index.len()).max().unwrap_or(0).max(1);
            let mut hm = Vec::with_capacity(b * nc * height * width);
            let mut index = vec![0i64; b * m];
            let mut mask = vec![0f32; b * m];
            let mut reg = vec![0f32; b * m * code];
            for (bi, t) in targets.iter().enumerate() {
                let t = &t[g];
                if t.heatmap.len() != nc * height * width {
                    return Err(Error::runtime(format!(
                        "group {g}: heatmap of {} cells, expected {}",
                        t.heatmap.len(),
                        nc * height * width
                    )));
                }
                hm.extend_from_slice(&t.heatmap);
                for (k, (&i, r)) in t.index.iter().zip(&t.regression).enumerate() {
                    index[bi * m + k] = i;
                    mask[bi * m + k] = 1.0;
                    reg[(bi * m + k) * code..(bi * m + k + 1) * code].copy_from_slice(&r[..code]);
                }
            }
            Ok(GroupBatch {
                heatmap: Tensor::from_slice(&hm).view([b as i64, nc as i64, height as i64, width as i64]).to_device(device),
                index: Tensor::from_slice(&index).view([b as i64, m as i64]).to_device(device),
                mask: Tensor::from_slice(&mask).view([b as i64, m as i64]).to_device(device),
                regression: Tensor::from_slice(&reg).view([b as i64, m as i64, code as i64]).to_device(device),
            })
        })
        .collect()
}

/// CornerNet focal loss of heatmap logits against a Gaussian target (OpenPCDet `neg_loss_cornernet`),
/// divided by the positive count of the whole batch (over every rank's scans: [`span`]).
pub fn focal_loss(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    let p = logits.sigmoid().clamp(1e-4, 1.0 - 1e-4);
    let pos = target.eq(1.0).to_kind(Kind::Float);
    let neg: Tensor = 1.0 - &pos;
    let one_minus_p: Tensor = 1.0 - &p;
    let pos_loss = (p.log() * one_minus_p.pow_tensor_scalar(2) * &pos).sum(Kind::Float);
    let one_minus_t: Tensor = 1.0 - target;
    let neg_loss = (one_minus_p.log() * p.pow_tensor_scalar(2) * one_minus_t.pow_tensor_scalar(4) * neg).sum(Kind::Float);
    let num_pos = span::total(pos.sum(Kind::Float).double_value(&[]))?.max(1.0);
    Ok(-(pos_loss + neg_loss) / num_pos)
}

/// Masked L1 at the centre cells per code dimension (`[code]`), divided by the object count of the
/// whole batch (clamped at 1). Non-finite targets are masked out.
pub fn reg_l1(pred: &Tensor, index: &Tensor, mask: &Tensor, target: &Tensor) -> Result<Tensor> {
    let (b, c) = (pred.size()[0], pred.size()[1]);
    let m = index.size()[1];
    let flat = pred.view([b, c, -1]).permute([0, 2, 1]); // [B, HW, C]
    let gathered = flat.gather(1, &index.unsqueeze(2).expand([b, m, c], false), false); // [B, M, C]
    let finite = target.isfinite().to_kind(Kind::Float) * mask.unsqueeze(2);
    let tgt = target.nan_to_num(0.0, 0.0, 0.0);
    let l1 = ((gathered - tgt).abs() * &finite).sum_dim_intlist([0i64, 1].as_slice(), false, Kind::Float);
    Ok(l1 / span::total(mask.sum(Kind::Float).double_value(&[]))?.max(1.0))
}

/// Loss terms (scalars for logging) and the total to back-propagate (with the batch spread over
/// ranks, this rank's shares).
#[derive(Debug)]
pub struct DetLoss {
    pub total: Tensor,
    pub heatmap: f64,
    pub bbox: f64,
    /// Per group: (heatmap, weighted L1).
    pub per_group: Vec<(f64, f64)>,
}

pub fn detection_loss(out: &DetectorOutput, targets: &[GroupBatch], cfg: &HeadConfig) -> Result<DetLoss> {
    if out.groups.len() != targets.len() {
        return Err(Error::runtime(format!("{} head groups but {} target groups", out.groups.len(), targets.len())));
    }
    let device = out.groups[0].heatmap.device();
    let w = Tensor::from_slice(&cfg.code_weights.iter().map(|&v| v as f32).collect::<Vec<_>>()).to_device(device);
    let mut total = Tensor::zeros([], (Kind::Float, device));
    let (mut hm_sum, mut box_sum) = (0.0, 0.0);
    let mut per_group = Vec::new();
    for (o, t) in out.groups.iter().zip(targets) {
        let hm = focal_loss(&o.heatmap, &t.heatmap)?;
        let loc = (reg_l1(&o.regression, &t.index, &t.mask, &t.regression)? * &w).sum(Kind::Float);
        total = total + &hm * cfg.cls_weight + &loc * cfg.loc_weight;
        let (h, l) = (hm.double_value(&[]), loc.double_value(&[]));
        hm_sum += h;
        box_sum += l;
        per_group.push((h, l));
    }
    Ok(DetLoss { total, heatmap: hm_sum, bbox: box_sum, per_group })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn focal_loss_matches_hand_values() {
        // One positive cell at p = sigmoid(0) = 0.5, one negative at p = 0.5 with target 0.5.
        let logits = Tensor::from_slice(&[0.0f32, 0.0]).view([1, 1, 1, 2]);
        let target = Tensor::from_slice(&[1.0f32, 0.5]).view([1, 1, 1, 2]);
        let l = focal_loss(&logits, &target).unwrap().double_value(&[]);
        let pos = (0.5f64).ln() * 0.25;
        let neg = (0.5f64).ln() * 0.25 * 0.5f64.powi(4);
        assert!((l + pos + neg).abs() < 1e-5, "{l}");
        // No positives: −neg (normalised by 1).
        let t0 = Tensor::from_slice(&[0.0f32, 0.0]).view([1, 1, 1, 2]);
        let l0 = focal_loss(&logits, &t0).unwrap().double_value(&[]);
        assert!((l0 + 2.0 * (0.5f64).ln() * 0.25).abs() < 1e-5);
    }

    #[test]
    fn l1_gathers_centres_and_masks_nan() {
        // pred [1, 2, 2, 2]: channel 0 = [[0,1],[2,3]], channel 1 = 10 + that.
        let pred = Tensor::from_slice(&[0.0f32, 1., 2., 3., 10., 11., 12., 13.]).view([1, 2, 2, 2]);
        let index = Tensor::from_slice(&[3i64, 0]).view([1, 2]);
        let mask = Tensor::from_slice(&[1.0f32, 0.0]).view([1, 2]);
        let target = Tensor::from_slice(&[2.0f32, f32::NAN, 100., 100.]).view([1, 2, 2]);
        let l = Vec::<f32>::try_from(reg_l1(&pred, &index, &mask, &target).unwrap()).unwrap();
        assert_eq!(l, vec![1.0, 0.0]);
    }
}
