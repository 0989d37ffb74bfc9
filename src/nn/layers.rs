//! Small layers with PyTorch's parameter names and initialisations: Linear, LayerNorm, BatchNorm1d,
//! DropPath (per row), GELU. Each stores its tensors under the names the Pointcept checkpoint uses.
use crate::error::{Error, Result};
use crate::util::rng::Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

/// Weight initialisation scheme (decided at construction).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum WeightInit {
    /// PyTorch / spconv defaults: weight and bias ~ U(±1/√fan_in) (kaiming_uniform with a = √5). PT-v3m1.
    #[default]
    TorchDefault,
    /// trunc_normal(std 0.02) weights (timm's bounds ±2 absolute), zero biases. PT-v3m2 / Sonata.
    TruncNormal,
}

/// A weight `[dims]` with fan-in `fan_in`, initialised by `init`.
pub fn init_weight(p: &nn::Path, name: &str, dims: &[i64], fan_in: i64, init: WeightInit) -> Result<Tensor> {
    match init {
        WeightInit::TorchDefault => {
            let b = 1.0 / (fan_in.max(1) as f64).sqrt();
            Ok(p.f_var(name, dims, nn::Init::Uniform { lo: -b, up: b })?)
        }
        WeightInit::TruncNormal => {
            let w = p.f_var(name, dims, nn::Init::Randn { mean: 0.0, stdev: 0.02 })?;
            tch::no_grad(|| -> Result<()> {
                let mut w2 = w.shallow_clone();
                let _ = w2.f_clamp_(-2.0, 2.0)?;
                Ok(())
            })?;
            Ok(w)
        }
    }
}

pub fn init_bias(p: &nn::Path, name: &str, dims: &[i64], fan_in: i64, init: WeightInit) -> Result<Tensor> {
    match init {
        WeightInit::TorchDefault => {
            let b = 1.0 / (fan_in.max(1) as f64).sqrt();
            Ok(p.f_var(name, dims, nn::Init::Uniform { lo: -b, up: b })?)
        }
        WeightInit::TruncNormal => Ok(p.f_zeros(name, dims)?),
    }
}

/// `nn.Linear(in, out)`: `weight [out, in]`, `bias [out]`.
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64, bias: bool, init: WeightInit) -> Result<Self> {
        let weight = init_weight(p, "weight", &[c_out, c_in], c_in, init)?;
        let bias = if bias { Some(init_bias(p, "bias", &[c_out], c_in, init)?) } else { None };
        Ok(Linear { weight, bias })
    }
    /// `[N, in] → [N, out]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, self.bias.as_ref())
    }
}

/// `nn.LayerNorm(C)` (eps 1e-5, affine).
#[derive(Debug)]
pub struct LayerNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    pub eps: f64,
}

impl LayerNorm {
    pub fn new(p: &nn::Path, c: i64) -> Result<Self> {
        Ok(LayerNorm { weight: p.f_ones("weight", &[c])?, bias: p.f_zeros("bias", &[c])?, eps: 1e-5 })
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let c = x.size()[x.dim() - 1];
        x.layer_norm([c], Some(&self.weight), Some(&self.bias), self.eps, true)
    }
}

/// `nn.BatchNorm1d(C, eps, momentum)` on an `[N, C]` matrix (statistics over active sites).
/// Running statistics are non-trainable variables (`running_mean`, `running_var`).
#[derive(Debug)]
pub struct BatchNorm1d {
    pub weight: Tensor,
    pub bias: Tensor,
    pub running_mean: Tensor,
    pub running_var: Tensor,
    pub eps: f64,
    pub momentum: f64,
}

impl BatchNorm1d {
    /// Pointcept's `bn_layer`: eps 1e-3, momentum 0.01.
    pub fn new(p: &nn::Path, c: i64) -> Result<Self> {
        Ok(BatchNorm1d {
            weight: p.f_ones("weight", &[c])?,
            bias: p.f_zeros("bias", &[c])?,
            running_mean: p.f_zeros_no_train("running_mean", &[c])?,
            running_var: p.f_ones_no_train("running_var", &[c])?,
            eps: 1e-3,
            momentum: 0.01,
        })
    }
    /// Training mode uses batch statistics and updates the running ones in place; with a
    /// cross-rank sum installed ([`set_batch_sum`], SyncBatchNorm) the statistics are those of
    /// every rank's rows together.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if train {
            if let Some(y) = BATCH_SUM.with(|s| s.borrow().as_ref().map(|sum| self.forward_synced(x, sum.as_ref()))) {
                return y;
            }
        }
        Ok(x.batch_norm(
            Some(&self.weight),
            Some(&self.bias),
            Some(&self.running_mean),
            Some(&self.running_var),
            train,
            self.momentum,
            self.eps,
            true,
        ))
    }

    /// torch.nn.SyncBatchNorm's training forward with two differentiable sums over ranks: the mean
    /// from (Σx, n), then the biased variance from Σ(x − mean)² (two passes, as stable as a local
    /// batch norm); the running variance takes the unbiased one, n / (n − 1).
    fn forward_synced(&self, x: &Tensor, sum: &dyn Fn(&Tensor) -> Result<Tensor>) -> Result<Tensor> {
        let c = self.weight.size()[0];
        let kind = x.kind();
        // The sums accumulate in float64, as libtorch's CPU batch norm accumulates its statistics.
        let acc = Kind::Double;
        let n_local = Tensor::from_slice(&[x.size()[0] as f64]).to_kind(acc).to_device(x.device());
        let first = sum(&Tensor::cat(&[x.sum_dim_intlist(0, false, acc), n_local], 0))?; // [C + 1]
        let n = first.narrow(0, c, 1);
        let mean = (first.narrow(0, 0, c) / &n).to_kind(kind);
        let centred = x - &mean;
        let var = (sum(&centred.square().sum_dim_intlist(0, false, acc))? / &n).to_kind(kind); // biased, [C]
        let y = centred * (&var + self.eps).rsqrt() * &self.weight + &self.bias;
        tch::no_grad(|| {
            let count = n.double_value(&[0]);
            let unbiased = var.detach() * (count / (count - 1.0).max(1.0));
            let m = self.momentum;
            self.running_mean.shallow_clone().copy_(&(&self.running_mean * (1.0 - m) + mean.detach() * m));
            self.running_var.shallow_clone().copy_(&(&self.running_var * (1.0 - m) + unbiased * m));
        });
        Ok(y)
    }
}

/// tch's `nn::BatchNorm` for `[N, C, H, W]` (the same variables, names and initialisation) whose
/// training forward takes SyncBatchNorm statistics over the rows `N·H·W` of every rank when a
/// cross-rank sum is installed ([`set_batch_sum`]).
#[derive(Debug)]
pub struct BatchNorm2d {
    inner: nn::BatchNorm,
    eps: f64,
    momentum: f64,
}

impl BatchNorm2d {
    pub fn new<'a>(p: impl std::borrow::Borrow<nn::Path<'a>>, c: i64, cfg: nn::BatchNormConfig) -> Self {
        let (eps, momentum) = (cfg.eps, cfg.momentum);
        BatchNorm2d { inner: nn::batch_norm2d(p, c, cfg), eps, momentum }
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        use tch::nn::ModuleT;
        let synced = train && BATCH_SUM.with(|s| s.borrow().is_some());
        let (Some(w), Some(b), true) = (&self.inner.ws, &self.inner.bs, synced) else {
            return Ok(self.inner.forward_t(x, train));
        };
        // [N, C, H, W] → rows [N·H·W, C], BatchNorm1d's synced statistics, and back.
        let size = x.size();
        let (n, c, h, wd) = (size[0], size[1], size[2], size[3]);
        let rows = x.permute([0, 2, 3, 1]).reshape([-1, c]);
        let bn = BatchNorm1d {
            weight: w.shallow_clone(),
            bias: b.shallow_clone(),
            running_mean: self.inner.running_mean.shallow_clone(),
            running_var: self.inner.running_var.shallow_clone(),
            eps: self.eps,
            momentum: self.momentum,
        };
        let y = bn.forward(&rows, true)?;
        Ok(y.reshape([n, h, wd, c]).permute([0, 3, 1, 2]))
    }
}

/// A differentiable sum of a tensor over data-parallel ranks (`train::dist` installs one for
/// SyncBatchNorm; none: per-rank statistics).
pub type BatchSum = Box<dyn Fn(&Tensor) -> Result<Tensor>>;

thread_local! {
    static BATCH_SUM: std::cell::RefCell<Option<BatchSum>> = const { std::cell::RefCell::new(None) };
}

/// Make every [`BatchNorm1d`] in training mode on this thread use statistics summed by `sum`
/// (`None`: each process's own).
pub fn set_batch_sum(sum: Option<BatchSum>) {
    BATCH_SUM.with(|s| *s.borrow_mut() = sum);
}

/// Exact (erf) GELU, PyTorch's default.
pub fn gelu(x: &Tensor) -> Tensor {
    x.gelu("none")
}

/// timm `DropPath` on `[N, C]` features: each row is zeroed with probability `p` and kept rows are
/// scaled by `1/(1−p)`. The mask comes from the caller's [`Rng`] (deterministic for a seed). `None`
/// (p = 0) is the identity, decided at construction.
#[derive(Debug, Clone, Copy)]
pub struct DropPath {
    pub p: f64,
}

impl DropPath {
    pub fn new(p: f64) -> Option<Self> {
        (p > 0.0).then_some(DropPath { p })
    }
    pub fn forward(&self, x: &Tensor, rng: &mut Rng) -> Result<Tensor> {
        let n = x.size()[0];
        let keep = 1.0 - self.p;
        let mask: Vec<f32> = (0..n).map(|_| if rng.uniform() < keep { (1.0 / keep) as f32 } else { 0.0 }).collect();
        let m = Tensor::f_from_slice(&mask)?.f_to_device(x.device())?.f_to_kind(x.kind())?.f_unsqueeze(1)?;
        Ok(x.f_mul(&m)?)
    }
}

/// Rows grouped by sample with one random key each ([`crate::nn::ptv3::PointBatch::keys`]).
#[derive(Debug, Clone, Copy)]
pub struct SampleKeys<'a> {
    /// Rows per sample, in row order.
    pub counts: &'a [i64],
    pub keys: &'a [u64],
}

impl DropPath {
    /// The mask of each sample from its own stream `(u, key)`, where `u` is one draw of `rng` for the
    /// whole call: a sample's mask is the same whatever it is batched with, and `rng` advances by
    /// one draw a call however many rows there are.
    pub fn forward_per_sample(&self, x: &Tensor, samples: SampleKeys, rng: &mut Rng) -> Result<Tensor> {
        let n = x.size()[0];
        if samples.counts.iter().sum::<i64>() != n || samples.counts.len() != samples.keys.len() {
            return Err(Error::runtime(format!(
                "drop path: {} rows but {} rows in {} samples with {} keys",
                n,
                samples.counts.iter().sum::<i64>(),
                samples.counts.len(),
                samples.keys.len()
            )));
        }
        let u = rng.next_u64();
        let keep = 1.0 - self.p;
        let mut mask: Vec<f32> = Vec::with_capacity(n as usize);
        for (&c, &key) in samples.counts.iter().zip(samples.keys) {
            let mut r = Rng::derived(u, &[key]);
            mask.extend((0..c).map(|_| if r.uniform() < keep { (1.0 / keep) as f32 } else { 0.0 }));
        }
        let m = Tensor::f_from_slice(&mask)?.f_to_device(x.device())?.f_to_kind(x.kind())?.f_unsqueeze(1)?;
        Ok(x.f_mul(&m)?)
    }
}

/// Apply an optional drop-path in training (per sample where the rows carry sample keys); identity
/// otherwise.
pub fn drop_path(dp: &Option<DropPath>, x: Tensor, train: bool, rng: &mut Rng, samples: Option<SampleKeys>) -> Result<Tensor> {
    match (dp, train, samples) {
        (Some(d), true, Some(s)) => d.forward_per_sample(&x, s, rng),
        (Some(d), true, None) => d.forward(&x, rng),
        _ => Ok(x),
    }
}

/// Number of elements of a floating tensor (parameter counting).
pub fn numel(t: &Tensor) -> i64 {
    if t.kind() == Kind::Int64 {
        0
    } else {
        t.numel() as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Keyed drop path: sample "7"'s mask is the same alone and after another sample (same generator
    /// state), each call takes one draw of the generator, and about p of the rows are dropped, the
    /// kept ones scaled by 1/(1 − p).
    #[test]
    fn per_sample_drop_path_masks_do_not_depend_on_batch_mates() {
        let d = DropPath { p: 0.25 };
        let ones = |n: i64| Tensor::ones([n, 2], (Kind::Float, tch::Device::Cpu));
        let mut r1 = Rng::new(3);
        let alone = d.forward_per_sample(&ones(400), SampleKeys { counts: &[400], keys: &[7] }, &mut r1).unwrap();
        let mut r2 = Rng::new(3);
        let both = d.forward_per_sample(&ones(700), SampleKeys { counts: &[300, 400], keys: &[9, 7] }, &mut r2).unwrap();
        assert!(alone.equal(&both.narrow(0, 300, 400)));
        assert_eq!(r1.next_u64(), r2.next_u64(), "one draw a call, whatever the rows");
        let v: Vec<f32> = Vec::try_from(&alone.select(1, 0)).unwrap();
        assert!(v.iter().all(|&x| x == 0.0 || (x - 1.0 / 0.75).abs() < 1e-6));
        let dropped = v.iter().filter(|&&x| x == 0.0).count();
        // Binomial(400, 0.25): mean 100, sd 8.7.
        assert!((60..140).contains(&dropped), "{dropped} of 400 dropped");
        assert!(d.forward_per_sample(&ones(5), SampleKeys { counts: &[4], keys: &[1] }, &mut r1).is_err());
    }
}
