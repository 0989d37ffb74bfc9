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

/// Widest range of `z / τ_T` the scaling form takes: every entry of its kernel is then at least
/// e^−80 ≈ 1.8e-35, a normal f32.
const SCALING_RANGE: f64 = 80.0;

/// Zipf-Sinkhorn on teacher cosine similarities `z` [N, K] (no gradient). The column marginals and
/// N are those of the whole batch, over every rank's rows ([`span`]).
///
/// Computed in the scaling form when the similarities' range allows it (2/τ_T ≤ 80, τ_T ≥ 0.025:
/// the paper's 0.035 does), else in the log domain ([`zipf_sinkhorn_log`], the definition). Both
/// run the same iterations, so they agree up to float rounding (tested); the choice depends on τ_T
/// alone, so every rank of a span takes the same one.
pub fn zipf_sinkhorn(z: &Tensor, tau_t: f64, alpha: f64, iters: usize) -> Result<SinkhornOut> {
    if iters == 0 || 2.0 / tau_t > SCALING_RANGE {
        return zipf_sinkhorn_log(z, tau_t, alpha, iters);
    }
    tch::no_grad(|| {
        let x = z.to_kind(Kind::Float) / tau_t;
        let (n_local, k) = x.size2()?;
        let n = span::count(n_local as usize)? as f64;
        let w = zipf_prior(k, alpha, x.device()); // [K]
        // Kernel K_ik = exp(x_ik − max_k' x_ik') ∈ [e^−2/τ, 1] for cosines: the row shifts are row
        // scalings, which the first row step absorbs.
        let log_kernel = if n_local == 0 { x.shallow_clone() } else { &x - x.amax([1], true) };
        let kernel = log_kernel.exp();
        // Plan diag(u) K diag(v): rows to mass 1/N, then columns to w_k, as in the log domain.
        let mut v = Tensor::ones([k], (Kind::Float, x.device()));
        let mut u = Tensor::zeros([n_local], (Kind::Float, x.device()));
        let mut col = Tensor::ones([k], (Kind::Float, x.device()));
        for _ in 0..iters {
            u = kernel.mv(&v).reciprocal() / n; // [N]
            col = span::sum(&kernel.tr().mv(&u))?; // [K] Σ_i u_i K_ik over every rank
            v = &w / &col;
        }
        let row_dev = (&u * kernel.mv(&v) * n).g_sub_scalar(1.0).abs();
        let row_err = span::mean(&row_dev)?.double_value(&[]);
        // Each column of the plan as a distribution over points: u_i K_ik / Σ_i u_i K_ik.
        let log_target = log_kernel + u.log().unsqueeze(1) - col.log().unsqueeze(0);
        Ok(SinkhornOut { log_target, row_err })
    })
}

/// Zipf-Sinkhorn in the log domain, the definition (module docs); [`zipf_sinkhorn`] uses it for
/// τ_T < 0.025.
pub fn zipf_sinkhorn_log(z: &Tensor, tau_t: f64, alpha: f64, iters: usize) -> Result<SinkhornOut> {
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

    /// The log-domain iterations in f64 (one process), the reference both f32 forms are held to.
    fn log_domain_f64(z: &Tensor, tau_t: f64, alpha: f64, iters: usize) -> Tensor {
        let (n, k) = z.size2().unwrap();
        let log_w = zipf_prior(k, alpha, tch::Device::Cpu).to_kind(Kind::Double).log();
        let mut lp = z.to_kind(Kind::Double) / tau_t;
        lp = &lp - lp.logsumexp([0, 1], false);
        for _ in 0..iters {
            lp = &lp - lp.logsumexp([1], true) - (n as f64).ln();
            lp = &lp - lp.logsumexp([0], true) + log_w.unsqueeze(0);
        }
        &lp - lp.logsumexp([0], true)
    }

    /// Cosines of random unit vectors in 16 dimensions against K unit prototypes (what the Softmap
    /// head gives), the paper's τ_T and α: the scaling form's log targets are as close to the f64
    /// log-domain iterations as the f32 log domain's are (float rounding), and its row error equals
    /// theirs, at the step's 3 iterations and at 50.
    #[test]
    fn scaling_form_equals_the_log_domain() {
        tch::manual_seed(4);
        let unit = |n: i64| {
            let x = Tensor::randn([n, 16], (Kind::Float, tch::Device::Cpu));
            &x / x.norm_scalaropt_dim(2.0, [1].as_slice(), true)
        };
        for (n, k, iters) in [(3000, 128, 3), (3000, 128, 50), (500, 1024, 3), (1, 8, 3)] {
            let z = unit(n).matmul(&unit(k).tr());
            let a = zipf_sinkhorn_log(&z, 0.035, 1.3, iters).unwrap();
            let b = zipf_sinkhorn(&z, 0.035, 1.3, iters).unwrap();
            let exact = log_domain_f64(&z, 0.035, 1.3, iters);
            let rel = |x: &Tensor| {
                ((x.to_kind(Kind::Double) - &exact).abs() / exact.abs().clamp_min(1.0)).max().double_value(&[])
            };
            // Measured (seed 4): at 3000×128 both f32 forms are 0.9–4.3e-6 (relative, |log| ≥ 1)
            // from the f64 iterations, the scaling form 1.9e-6 at 3 iterations, 3.4e-6 at 50.
            let (ra, rb) = (rel(&a.log_target), rel(&b.log_target));
            assert!(rb < 5e-6 && rb <= 3.0 * ra + 1e-6, "{n}×{k}, {iters} iterations: {rb:e} from f64 (log domain {ra:e})");
            assert!((a.row_err - b.row_err).abs() < 1e-5, "{n}×{k}: row error {} vs {}", a.row_err, b.row_err);
        }
        // Below τ_T = 0.025 the log domain is used as it is.
        let z = unit(50).matmul(&unit(8).tr());
        let (a, b) = (zipf_sinkhorn_log(&z, 0.01, 1.3, 3).unwrap(), zipf_sinkhorn(&z, 0.01, 1.3, 3).unwrap());
        assert_eq!((&a.log_target - &b.log_target).abs().max().double_value(&[]), 0.0);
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
