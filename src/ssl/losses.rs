//! The geometric (offset) loss of GhostPoint's Eq. geo, averaged over the loss set:
//! ℓ(i) = | ‖o_i‖ − ‖δ̃_i‖ | + 1 − o_i·δ̃_i / (‖o_i‖ ‖δ̃_i‖ + ε).
use tch::{Kind, Tensor};

pub fn offset_loss(pred: &Tensor, target: &Tensor) -> Tensor {
    if pred.size()[0] == 0 {
        return Tensor::zeros([], (Kind::Float, pred.device()));
    }
    let pn = pred.norm_scalaropt_dim(2.0, [1].as_slice(), false);
    let tn = target.norm_scalaropt_dim(2.0, [1].as_slice(), false);
    let cos = (pred * target).sum_dim_intlist([1].as_slice(), false, Kind::Float) / (&pn * &tn + 1e-6);
    ((&pn - &tn).abs() + 1.0 - cos).mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_loss_values() {
        let t = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0, 2.0, 0.0]).view([2, 3]);
        assert!(offset_loss(&t, &t).double_value(&[]).abs() < 1e-5);
        // Opposite direction, same length: 1 − (−1) = 2.
        assert!((offset_loss(&(-&t), &t).double_value(&[]) - 2.0).abs() < 1e-5);
        // Same direction, double length: | 2 − 1 | and | 4 − 2 | → mean 1.5.
        assert!((offset_loss(&(&t * 2.0), &t).double_value(&[]) - 1.5).abs() < 1e-5);
    }
}
