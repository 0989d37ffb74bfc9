//! The segmentation loss of Pointcept's nuScenes configs: cross-entropy plus the Lovász-softmax
//! (Berman et al., CVPR 2018; `classes='present'`, over all points of the batch), each weight 1, no
//! class weights, ignore points left out.
use serde::{Deserialize, Serialize};
use tch::{Kind, Reduction, Tensor};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegLossConfig {
    pub ce_weight: f64,
    pub lovasz_weight: f64,
}

impl Default for SegLossConfig {
    fn default() -> Self {
        SegLossConfig { ce_weight: 1.0, lovasz_weight: 1.0 }
    }
}

/// The loss and its parts.
pub struct SegLoss {
    pub total: Tensor,
    pub ce: f64,
    pub lovasz: f64,
}

/// `logits [P, C]`, `target [P]` int64 in 0..C (ignore points already removed).
pub fn seg_loss(logits: &Tensor, target: &Tensor, cfg: &SegLossConfig) -> SegLoss {
    let ce = logits.cross_entropy_loss::<Tensor>(target, None, Reduction::Mean, -100, 0.0);
    let lovasz = lovasz_softmax(&logits.softmax(1, Kind::Float), target);
    let total = &ce * cfg.ce_weight + &lovasz * cfg.lovasz_weight;
    SegLoss { ce: ce.double_value(&[]), lovasz: lovasz.double_value(&[]), total }
}

/// Lovász-softmax over the classes present in `target`: for class c, the errors `|1[y = c] − p_c|`
/// sorted in decreasing order, dotted with the gradient of the Lovász extension of the Jaccard loss
/// at the sorted ground truth. Mean over the present classes; 0 when `target` is empty.
pub fn lovasz_softmax(probs: &Tensor, target: &Tensor) -> Tensor {
    let classes = probs.size()[1];
    let mut losses = Vec::new();
    for c in 0..classes {
        let fg = target.eq(c).to_kind(Kind::Float); // [P]
        if fg.sum(Kind::Float).double_value(&[]) == 0.0 {
            continue;
        }
        let errors = (&fg - probs.select(1, c)).abs();
        let (sorted, perm) = errors.sort(0, true);
        let grad = lovasz_grad(&fg.index_select(0, &perm));
        losses.push(sorted.dot(&grad));
    }
    if losses.is_empty() {
        return probs.sum(Kind::Float) * 0.0;
    }
    Tensor::stack(&losses, 0).mean(Kind::Float)
}

/// Gradient of the Lovász extension w.r.t. sorted errors: `J[i] − J[i−1]` of the Jaccard loss
/// `J[i] = 1 − (|fg| − cumsum(fg)[i]) / (|fg| + cumsum(1 − fg)[i])`.
fn lovasz_grad(fg_sorted: &Tensor) -> Tensor {
    let gts = fg_sorted.sum(Kind::Float);
    let inter = &gts - fg_sorted.cumsum(0, Kind::Float);
    let union = &gts + (fg_sorted.ones_like() - fg_sorted).cumsum(0, Kind::Float);
    let jaccard = (inter / union).neg() + 1.0;
    let p = jaccard.size()[0];
    if p > 1 {
        let diff = jaccard.narrow(0, 1, p - 1) - jaccard.narrow(0, 0, p - 1);
        Tensor::cat(&[jaccard.narrow(0, 0, 1), diff], 0)
    } else {
        jaccard
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Worked by hand (Berman's algorithm step by step in the comments).
    #[test]
    fn lovasz_softmax_hand_cases() {
        let probs = Tensor::from_slice(&[0.8f32, 0.2, 0.4, 0.6]).view([2, 2]);
        // Both points class 0: errors |1 − 0.8| = 0.2, |1 − 0.4| = 0.6, sorted [0.6, 0.2] with fg
        // [1, 1]: inter [1, 0], union [2, 2], J [0.5, 1], grad [0.5, 0.5] → 0.4. Class 1 absent.
        let l = lovasz_softmax(&probs, &Tensor::from_slice(&[0i64, 0]));
        assert!((l.double_value(&[]) - 0.4).abs() < 1e-6);
        // Labels [0, 1]. Class 0: errors [0.2, 0.4] → sorted [0.4, 0.2], fg [0, 1]: inter [1, 0],
        // union [2, 2], grad [0.5, 0.5] → 0.3. Class 1: errors [0.2, 0.4] → sorted [0.4, 0.2], fg
        // [1, 0]: inter [0, 0], union [1, 2], J [1, 1], grad [1, 0] → 0.4. Mean 0.35.
        let l = lovasz_softmax(&probs, &Tensor::from_slice(&[0i64, 1]));
        assert!((l.double_value(&[]) - 0.35).abs() < 1e-6);
        // Perfect one-hot probabilities give 0.
        let one_hot = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 1.0]).view([2, 2]);
        assert!(lovasz_softmax(&one_hot, &Tensor::from_slice(&[0i64, 1])).double_value(&[]).abs() < 1e-7);
    }

    /// The gradient flows to the probabilities (the sort's permutation is constant).
    #[test]
    fn lovasz_softmax_has_a_gradient() {
        let logits = Tensor::from_slice(&[0.3f32, -0.2, 0.1, 0.5, 0.0, 0.2]).view([3, 2]).set_requires_grad(true);
        let t = Tensor::from_slice(&[0i64, 1, 1]);
        let loss = seg_loss(&logits, &t, &SegLossConfig::default());
        loss.total.backward();
        assert!(logits.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
        // CE by hand: mean of −log softmax at the targets.
        let lse = |a: f64, b: f64| (a.exp() + b.exp()).ln();
        let ce = ((lse(0.3, -0.2) - 0.3) + (lse(0.1, 0.5) - 0.5) + (lse(0.0, 0.2) - 0.2)) / 3.0;
        assert!((loss.ce - ce).abs() < 1e-6, "{} vs {ce}", loss.ce);
    }
}
