//! DOS Softmaps with Zipf-Sinkhorn targets (spec §3.2–3.4). A softmap normalises each prototype's
//! similarities over the points (columns sum to 1), not each point over the prototypes.
//!
//! Teacher target: P = exp(Z/τ_T) normalised to mass 1 (log domain), then T times: rows to mass 1/N
//! each, columns to the Zipf prior w_k = k^−α / Σ k'^−α (prototype rank = index); finally each column
//! is normalised into a distribution over points. Student: log-softmax over points of Z_S/τ_S.
//! Loss: (1/K) Σ_k KL(S_T(:,k) ‖ S_S(:,k)).
use crate::error::Result;
use crate::nn::span;
use tch::{Kind, Tensor};

/// The Zipf prior over K prototypes, as a [K] tensor on `device`.
pub fn zipf_prior(k: i64, alpha: f64, device: tch::Device) -> Tensor {
    let r = Tensor::arange_start(1, k + 1, (Kind::Float, device)).pow_tensor_scalar(-alpha);
    &r / r.sum(Kind::Float)
}

/// Result of the teacher's Zipf-Sinkhorn.
pub struct SinkhornOut {
    /// log S_T [N, K]: each column a log-distribution over the N points.
    pub log_target: Tensor,
    /// Mean |N · row mass − 1| after the last iteration (0 = row marginals met).
    pub row_err: f64,
}

/// Zipf-Sinkhorn on teacher cosine similarities `z` [N, K] (no gradient). The column marginals and
/// N are those of the whole batch, over every rank's rows ([`span`]).
pub fn zipf_sinkhorn(z: &Tensor, tau_t: f64, alpha: f64, iters: usize) -> Result<SinkhornOut> {
    tch::no_grad(|| {
        let z = z.to_kind(Kind::Float);
        let (n, k) = z.size2()?;
        let n = span::count(n as usize)?;
        let log_w = zipf_prior(k, alpha, z.device()).log(); // [K]
        let mut lp = &z / tau_t;
        lp = &lp - span::lse_all(&lp)?; // total mass 1
        let log_n = (n as f64).ln();
        for _ in 0..iters {
            lp = &lp - lp.logsumexp([1], true) - log_n; // rows: mass 1/N
            lp = &lp - span::lse_rows(&lp)? + log_w.unsqueeze(0); // columns: mass w_k
        }
        let row_dev = (lp.logsumexp([1], false) + log_n).exp().g_sub_scalar(1.0).abs();
        let row_err = span::mean(&row_dev)?.double_value(&[]);
        let log_target = &lp - span::lse_rows(&lp)?;
        Ok(SinkhornOut { log_target, row_err })
    })
}

/// Student log-softmap: log-softmax over points (dim 0) of `z`/τ_S, over every rank's points.
pub fn log_softmap(z: &Tensor, tau_s: f64) -> Result<Tensor> {
    let x = z.to_kind(Kind::Float) / tau_s;
    if span::size() == 1 {
        return Ok(x.log_softmax(0, Kind::Float));
    }
    let lse = span::lse_rows(&x)?;
    Ok(x - lse)
}

/// (1/K) Σ_k KL(target(:,k) ‖ student(:,k)) with both given as log-probabilities [N, K] (a sum over
/// rows: with a span, this rank's share).
pub fn softmap_kl(log_target: &Tensor, log_student: &Tensor) -> Tensor {
    let k = log_target.size()[1] as f64;
    (log_target.exp() * (log_target - log_student)).sum(Kind::Float) / k
}

/// The per-voxel ("row") alternative for the predictor loss (spec §7.3 switch): KL between the
/// row-normalised Sinkhorn target and the student's softmax over prototypes, averaged over voxels.
pub fn row_kl(log_target_cols: &Tensor, z_student: &Tensor, tau_s: f64) -> Result<Tensor> {
    let lt = log_target_cols - log_target_cols.logsumexp([1], true);
    let ls = (z_student.to_kind(Kind::Float) / tau_s).log_softmax(1, Kind::Float);
    span::mean(&(lt.exp() * (&lt - ls)).sum_dim_intlist([1].as_slice(), false, Kind::Float))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marginals_match_the_zipf_prior() {
        tch::manual_seed(0);
        let (n, k) = (400, 32);
        let z = Tensor::rand([n, k], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
        let out = zipf_sinkhorn(&z, 0.035, 1.3, 200).unwrap();
        assert!(out.row_err < 1e-3, "row marginals not met: {}", out.row_err);
        // Columns of the target are distributions over points.
        let cs = out.log_target.exp().sum_dim_intlist([0].as_slice(), false, Kind::Float);
        assert!((cs - 1.0).abs().max().double_value(&[]) < 1e-4);
        // Prototype usage (argmax assignment mass) follows the prior: recover it from the plan by
        // re-running without the final normalisation.
        let lp = {
            let log_w = zipf_prior(k, 1.3, tch::Device::Cpu).log();
            let mut lp = &z / 0.035;
            lp = &lp - lp.logsumexp([0, 1], false);
            for _ in 0..200 {
                lp = &lp - lp.logsumexp([1], true) - (n as f64).ln();
                lp = &lp - lp.logsumexp([0], true) + log_w.unsqueeze(0);
            }
            lp
        };
        let col_mass = lp.exp().sum_dim_intlist([0].as_slice(), false, Kind::Float);
        let w = zipf_prior(k, 1.3, tch::Device::Cpu);
        assert!((&col_mass - &w).abs().max().double_value(&[]) < 1e-5);
        assert!(w.double_value(&[0]) > 10.0 * w.double_value(&[k - 1]));
        // α = 0 is uniform Sinkhorn.
        let u = zipf_prior(8, 0.0, tch::Device::Cpu);
        assert!((u - 0.125).abs().max().double_value(&[]) < 1e-7);
    }

    #[test]
    fn kl_is_zero_for_equal_maps_and_positive_otherwise() {
        tch::manual_seed(1);
        let z = Tensor::randn([50, 8], (Kind::Float, tch::Device::Cpu));
        let a = log_softmap(&z, 0.05).unwrap();
        assert!(softmap_kl(&a, &a).double_value(&[]).abs() < 1e-6);
        let b = log_softmap(&(z.shallow_clone() * 0.5), 0.05).unwrap();
        assert!(softmap_kl(&a, &b).double_value(&[]) > 1e-3);
        assert!(row_kl(&a, &z, 0.05).unwrap().double_value(&[]).is_finite());
    }
}
