//! The geometric (offset) loss of GhostPoint's Eq. geo, averaged over the loss set:
//! ℓ(i) = | ‖o_i‖ − ‖δ̃_i‖ | + 1 − o_i·δ̃_i / (‖o_i‖ ‖δ̃_i‖ + ε); and the "+Box regression"
//! variant's smooth-L1 box loss and per-voxel box targets.
use crate::error::Result;
use crate::nn::span;
use tch::{Kind, Tensor};

pub fn offset_loss(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    let pn = pred.norm_scalaropt_dim(2.0, [1].as_slice(), false);
    let tn = target.norm_scalaropt_dim(2.0, [1].as_slice(), false);
    let cos = (pred * target).sum_dim_intlist([1].as_slice(), false, Kind::Float) / (&pn * &tn + 1e-6);
    span::mean(&((&pn - &tn).abs() + 1.0 - cos))
}

/// Box regression: smooth-L1 with `beta`, summed over the 8 box parameters, averaged over voxels.
pub fn box_loss(pred: &Tensor, target: &Tensor, beta: f64) -> Result<Tensor> {
    span::mean(&pred.smooth_l1_loss(target, tch::Reduction::None, beta).sum_dim_intlist([1].as_slice(), false, Kind::Float))
}

/// The box target of a voxel at `x` in the fitted box `b`: (Δcentre, log size, sin 2ψ, cos 2ψ).
pub fn box_target(b: &crate::geom::boxes::Box3d, x: [f32; 3]) -> [f32; 8] {
    let l = |v: f64| v.max(1e-3).ln() as f32;
    [
        (b.center[0] - x[0] as f64) as f32,
        (b.center[1] - x[1] as f64) as f32,
        (b.center[2] - x[2] as f64) as f32,
        l(b.size[0]),
        l(b.size[1]),
        l(b.size[2]),
        (2.0 * b.yaw).sin() as f32,
        (2.0 * b.yaw).cos() as f32,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_loss_values() {
        let t = Tensor::zeros([2, 8], (Kind::Float, tch::Device::Cpu));
        assert!(box_loss(&t, &t, 1.0).unwrap().double_value(&[]).abs() < 1e-7);
        // |d| = 2 ≥ β = 1 on one parameter of one row: 2 − β/2 = 1.5, averaged over 2 rows.
        let p = t.copy();
        let _ = p.get(0).get(3).fill_(2.0);
        assert!((box_loss(&p, &t, 1.0).unwrap().double_value(&[]) - 0.75).abs() < 1e-6);
        let b = crate::geom::boxes::Box3d::new([1.0, 2.0, 0.5], [4.0, 2.0, 1.0], std::f64::consts::FRAC_PI_4);
        let g = box_target(&b, [0.0, 0.0, 0.0]);
        assert_eq!(&g[..3], &[1.0, 2.0, 0.5]);
        assert!((g[3] - 4f32.ln()).abs() < 1e-6 && (g[6] - 1.0).abs() < 1e-6 && g[7].abs() < 1e-6);
    }

    #[test]
    fn offset_loss_values() {
        let t = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0, 2.0, 0.0]).view([2, 3]);
        assert!(offset_loss(&t, &t).unwrap().double_value(&[]).abs() < 1e-5);
        // Opposite direction, same length: 1 − (−1) = 2.
        assert!((offset_loss(&(-&t), &t).unwrap().double_value(&[]) - 2.0).abs() < 1e-5);
        // Same direction, double length: | 2 − 1 | and | 4 − 2 | → mean 1.5.
        assert!((offset_loss(&(&t * 2.0), &t).unwrap().double_value(&[]) - 1.5).abs() < 1e-5);
    }
}
