//! The segmentation loss of Pointcept's nuScenes configs: cross-entropy plus the Lovász-softmax
//! (Berman et al., CVPR 2018; `classes='present'`, over all points of the batch), each weight 1, no
//! class weights, ignore points left out.
use crate::error::Result;
use crate::nn::span;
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

/// The loss and its parts (this rank's shares when the batch is spread over ranks, [`crate::nn::span`]).
pub struct SegLoss {
    pub total: Tensor,
    pub ce: f64,
    pub lovasz: f64,
}

/// `logits [P, C]`, `target [P]` int64 in 0..C (ignore points already removed). Spread over ranks,
/// both terms are those of the whole batch: the cross-entropy's mean over every rank's points, the
/// Lovász-softmax over their joint order ([`lovasz_softmax`]).
pub fn seg_loss(logits: &Tensor, target: &Tensor, cfg: &SegLossConfig) -> Result<SegLoss> {
    let ce = if span::size() == 1 {
        logits.cross_entropy_loss::<Tensor>(target, None, Reduction::Mean, -100, 0.0)
    } else {
        span::mean(&logits.cross_entropy_loss::<Tensor>(target, None, Reduction::None, -100, 0.0))?
    };
    let lovasz = lovasz_softmax(&logits.softmax(1, Kind::Float), target)?;
    let total = &ce * cfg.ce_weight + &lovasz * cfg.lovasz_weight;
    Ok(SegLoss { ce: ce.double_value(&[]), lovasz: lovasz.double_value(&[]), total })
}

/// Lovász-softmax over the classes present in `target`: for class c, the errors `|1[y = c] − p_c|`
/// sorted in decreasing order, dotted with the gradient of the Lovász extension of the Jaccard loss
/// at the sorted ground truth. Mean over the present classes; 0 when `target` is empty.
///
/// Spread over ranks: given the order of the errors, the extension is linear in them, so every rank
/// sorts the gathered errors of the whole batch (no gradient), takes the Lovász gradient of that
/// order, and dots its own errors with their entries of it. The shares sum to the whole batch's
/// loss, and each rank's errors get the gradient they have in it.
pub fn lovasz_softmax(probs: &Tensor, target: &Tensor) -> Result<Tensor> {
    let classes = probs.size()[1];
    let onehot = target.one_hot(classes).to_kind(Kind::Float); // [P, C]
    let errors = (&onehot - probs).abs();
    let spread = span::size() > 1;
    let (all_target, offset) = span::gather_rows(target)?;
    let all_errors = if spread { Some(span::gather_rows(&errors)?.0) } else { None };
    let mut losses = Vec::new();
    for c in 0..classes {
        let fg_all = all_target.eq(c).to_kind(Kind::Float); // [N]
        if fg_all.sum(Kind::Float).double_value(&[]) == 0.0 {
            continue;
        }
        let mine = errors.select(1, c);
        losses.push(match &all_errors {
            None => class_share(&mine, &mine, &fg_all, 0),
            Some(all) => class_share(&mine, &all.select(1, c), &fg_all, offset),
        });
    }
    if losses.is_empty() {
        return Ok(probs.sum(Kind::Float) * 0.0);
    }
    Ok(Tensor::stack(&losses, 0).mean(Kind::Float))
}

/// One class's Lovász term, the share of the rows `mine [p]` that sit at `offset` in the whole
/// batch's errors `all [N]` (ground truth `fg_all [N]`): their errors dotted with their entries of
/// the Lovász gradient at the order of `all`. With `mine` = `all`, the whole term.
fn class_share(mine: &Tensor, all: &Tensor, fg_all: &Tensor, offset: i64) -> Tensor {
    let (_, perm) = all.detach().sort(0, true);
    let g = fg_all.zeros_like().index_copy(0, &perm, &lovasz_grad(&fg_all.index_select(0, &perm)));
    mine.dot(&g.narrow(0, offset, mine.size()[0]))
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
        let l = lovasz_softmax(&probs, &Tensor::from_slice(&[0i64, 0])).unwrap();
        assert!((l.double_value(&[]) - 0.4).abs() < 1e-6);
        // Labels [0, 1]. Class 0: errors [0.2, 0.4] → sorted [0.4, 0.2], fg [0, 1]: inter [1, 0],
        // union [2, 2], grad [0.5, 0.5] → 0.3. Class 1: errors [0.2, 0.4] → sorted [0.4, 0.2], fg
        // [1, 0]: inter [0, 0], union [1, 2], J [1, 1], grad [1, 0] → 0.4. Mean 0.35.
        let l = lovasz_softmax(&probs, &Tensor::from_slice(&[0i64, 1])).unwrap();
        assert!((l.double_value(&[]) - 0.35).abs() < 1e-6);
        // Perfect one-hot probabilities give 0.
        let one_hot = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 1.0]).view([2, 2]);
        assert!(lovasz_softmax(&one_hot, &Tensor::from_slice(&[0i64, 1])).unwrap().double_value(&[]).abs() < 1e-7);
    }

    /// The spread form's identity: the shares of two row blocks at their offsets sum to the whole
    /// batch's term, and their gradients are the whole term's gradient rows (2 ranks of one batch).
    #[test]
    fn lovasz_shares_of_row_blocks_sum_to_the_whole_term() {
        tch::manual_seed(3);
        let e = Tensor::rand([9], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let fg = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0]);
        let whole = class_share(&e, &e, &fg, 0);
        let sorted = e.detach().sort(0, true).0;
        let by_sort = sorted.dot(&lovasz_grad(&fg.index_select(0, &e.detach().sort(0, true).1)));
        assert!((whole.double_value(&[]) - by_sort.double_value(&[])).abs() < 1e-6, "gathered order = sorted form");
        whole.backward();
        let g_whole = e.grad().copy();
        let _ = e.grad().zero_();
        let (a, b) = (e.narrow(0, 0, 4), e.narrow(0, 4, 5));
        let shares = class_share(&a, &e, &fg, 0) + class_share(&b, &e, &fg, 4);
        assert!((shares.double_value(&[]) - whole.double_value(&[])).abs() < 1e-6);
        shares.backward();
        assert!((e.grad() - g_whole).abs().max().double_value(&[]) < 1e-7, "the same gradient rows");
    }

    /// The gradient flows to the probabilities (the sort's permutation is constant).
    #[test]
    fn lovasz_softmax_has_a_gradient() {
        let logits = Tensor::from_slice(&[0.3f32, -0.2, 0.1, 0.5, 0.0, 0.2]).view([3, 2]).set_requires_grad(true);
        let t = Tensor::from_slice(&[0i64, 1, 1]);
        let loss = seg_loss(&logits, &t, &SegLossConfig::default()).unwrap();
        loss.total.backward();
        assert!(logits.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
        // CE by hand: mean of −log softmax at the targets.
        let lse = |a: f64, b: f64| (a.exp() + b.exp()).ln();
        let ce = ((lse(0.3, -0.2) - 0.3) + (lse(0.1, 0.5) - 0.5) + (lse(0.0, 0.2) - 0.2)) / 3.0;
        assert!((loss.ce - ce).abs() < 1e-6, "{} vs {ce}", loss.ce);
    }
}
