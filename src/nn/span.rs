//! A training batch whose rows are spread over data-parallel ranks. The batch-wide reductions of the
//! losses run over the rows of every rank: in pretraining the Zipf-Sinkhorn and Softmap column
//! marginals (logsumexp over the points of the batch) and the row count of every mean, as Sonata
//! all-reduces its Sinkhorn marginals; in detection the focal loss's positive count and the
//! regression's object count. So W ranks of b scans compute the loss of one process with W·b
//! scans. The student's column normaliser needs the gradient of the other ranks' rows: it goes
//! through c10d's differentiable all-reduce.
//!
//! A rank's loss is then its *share* of the batch loss (the shares sum to it); the training loops
//! scale it by the world size, since the gradient average over ranks divides by it.
//!
//! Without a span installed (one process, or `dist.sync_marginals: false`) every function is the
//! plain local reduction. Every rank must call the same functions in the same order: callers decide
//! on global counts ([`count`]), never on their own rows alone.
use crate::error::{Error, Result};
use ghostpoint_dist::World;
use std::rc::Rc;
use tch::{Kind, Tensor};

thread_local! {
    static SPAN: std::cell::RefCell<Option<Rc<World>>> = const { std::cell::RefCell::new(None) };
}

/// Spread the objective's reductions over `world`'s ranks on this thread (`None`: local).
pub fn install(world: Option<Rc<World>>) {
    SPAN.with(|s| *s.borrow_mut() = world);
}

fn world() -> Option<Rc<World>> {
    SPAN.with(|s| s.borrow().clone())
}

fn err(e: ghostpoint_dist::DistError) -> Error {
    Error::runtime(format!("distributed (loss marginals): {e}"))
}

/// Ranks the batch is spread over (1 without a span).
pub fn size() -> usize {
    world().map_or(1, |w| w.size)
}

/// Rows of every rank: `n` summed over ranks.
pub fn count(n: usize) -> Result<usize> {
    Ok(total(n as f64)?.round() as usize)
}

/// A host value summed over ranks (`x` without a span).
pub fn total(x: f64) -> Result<f64> {
    match world() {
        None => Ok(x),
        Some(w) => w.sum_f64(x).map_err(err),
    }
}

/// Sums over ranks of host values (the logged loss terms), element-wise.
pub fn sum_values(v: &[f64]) -> Result<Vec<f64>> {
    match world() {
        None => Ok(v.to_vec()),
        Some(w) => {
            let mut t = Tensor::from_slice(v).to_kind(Kind::Double);
            w.all_reduce_sum(&mut t).map_err(err)?;
            Ok(Vec::try_from(&t)?)
        }
    }
}

fn to_cpu(t: &Tensor) -> Tensor {
    if t.device() == tch::Device::Cpu {
        t.contiguous()
    } else {
        t.to_device(tch::Device::Cpu).contiguous()
    }
}

/// `x` summed element-wise over ranks (no gradient): `x` itself without a span.
pub fn sum(x: &Tensor) -> Result<Tensor> {
    let Some(w) = world() else { return Ok(x.shallow_clone()) };
    let mut t = x.detach().to_device(tch::Device::Cpu).contiguous().copy();
    w.all_reduce_sum(&mut t).map_err(err)?;
    Ok(t.to_device(x.device()))
}

/// `log Σ_rows exp(x)` per column over the rows of every rank: `x [N, K] → [1, K]`, differentiable
/// in `x`. With a span: each rank's column maxima are gathered (no gradient) and shift the exponent,
/// the shifted column sums go through the differentiable all-reduce. A rank may have no rows.
pub fn lse_rows(x: &Tensor) -> Result<Tensor> {
    let Some(w) = world() else { return Ok(x.logsumexp([0], true)) };
    let kind = x.kind();
    let k = x.size()[1];
    let local_max = if x.size()[0] == 0 {
        Tensor::full([k], f64::NEG_INFINITY, (kind, x.device()))
    } else {
        x.detach().amax([0], false)
    };
    let all = w.all_gather(&to_cpu(&local_max)).map_err(err)?; // [W, K]
    let m = all.amax([0], true).to_device(x.device()); // [1, K]
    // Columns without a row anywhere: shift 0 (their sum is 0, the logsumexp −∞).
    let m = m.where_self(&m.isfinite(), &m.zeros_like());
    let s = (x - &m).exp().sum_dim_intlist([0].as_slice(), true, kind); // [1, K]
    let total = w.all_reduce_sum_autograd(&to_cpu(&s)).map_err(err)?.to_device(x.device());
    Ok(total.log() + m)
}

/// `log Σ exp(x)` over every entry of every rank's `x [N, K]` (a scalar).
pub fn lse_all(x: &Tensor) -> Result<Tensor> {
    match world() {
        None => Ok(x.logsumexp([0, 1], false)),
        Some(_) => Ok(lse_rows(x)?.logsumexp([0, 1], false)),
    }
}

/// The rows `x [n, ...]` of every rank, concatenated in rank order (not differentiable), and the
/// row at which this rank's own begin: `(x, 0)` without a span. For a batch-wide function that is
/// not a sum of row terms (the Lovász-softmax's sort), computed whole on every rank.
pub fn gather_rows(x: &Tensor) -> Result<(Tensor, i64)> {
    let Some(w) = world() else { return Ok((x.shallow_clone(), 0)) };
    let device = x.device();
    let host = x.detach().to_device(tch::Device::Cpu).contiguous();
    let n = host.size().first().copied().unwrap_or(0);
    let lens = w.all_gather(&Tensor::from_slice(&[n])).map_err(err)?;
    let lens: Vec<i64> = Vec::try_from(&lens.view([-1]))?;
    let max = lens.iter().copied().max().unwrap_or(0);
    let mut shape = host.size();
    shape[0] = max - n;
    let padded = Tensor::cat(&[host, Tensor::zeros(shape.as_slice(), (x.kind(), tch::Device::Cpu))], 0);
    let all = w.all_gather(&padded).map_err(err)?; // [W, max, ...]
    let parts: Vec<Tensor> = lens.iter().enumerate().map(|(r, &l)| all.get(r as i64).narrow(0, 0, l)).collect();
    let offset = lens[..w.rank].iter().sum();
    Ok((Tensor::cat(&parts, 0).to_device(device), offset))
}

/// The mean of per-row values `rows [n]` over the rows of every rank (this rank's share: its sum
/// over the global count); 0 when no rank has a row.
pub fn mean(rows: &Tensor) -> Result<Tensor> {
    let n_local = rows.size().first().copied().unwrap_or(0) as usize;
    if world().is_none() {
        return Ok(if n_local == 0 { Tensor::zeros([], (Kind::Float, rows.device())) } else { rows.mean(Kind::Float) });
    }
    let n = count(n_local)?;
    if n == 0 {
        return Ok(Tensor::zeros([], (Kind::Float, rows.device())));
    }
    Ok(rows.sum(Kind::Float) / n as f64)
}
