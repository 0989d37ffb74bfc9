//! Segment reductions over sorted CSR segments (`segment_reduce` with offsets; native CPU/CUDA kernels
//! with autograd), and the cluster structure of a pooling step (PTv3 §A7, D6).
use crate::error::{Error, Result};
use crate::nn::voxel::unique;
use tch::{Kind, Tensor};

/// Reduction kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reduce {
    Max,
    Mean,
    Sum,
}

/// Reduce rows `data [N, ...]` (already grouped by segment) over the CSR pointer `offsets [M+1]`.
pub fn segment(data: &Tensor, offsets: &Tensor, reduce: Reduce) -> Result<Tensor> {
    let (name, initial) = match reduce {
        // The initial value joins every segment's reduction: −∞ is neutral for max.
        Reduce::Max => ("max", f64::NEG_INFINITY),
        Reduce::Mean => ("mean", 0.0),
        Reduce::Sum => ("sum", 0.0),
    };
    Ok(Tensor::f_segment_reduce(data, name, None::<&Tensor>, None, Some(offsets), 0, false, initial)?)
}

/// Points grouped into clusters (one pooling step).
#[derive(Debug)]
pub struct Clusters {
    /// `[M]` sorted unique cluster keys.
    pub keys: Tensor,
    /// `[N]` cluster of every point (Pointcept's `pooling_inverse`).
    pub inverse: Tensor,
    /// `[N]` points sorted by cluster (stable: input order within a cluster).
    pub indices: Tensor,
    /// `[M+1]` CSR pointer into `indices`.
    pub idx_ptr: Tensor,
    /// `[M]` first member of each cluster.
    pub head: Tensor,
}

impl Clusters {
    /// Group rows by an int64 key.
    pub fn from_keys(keys: &Tensor) -> Result<Self> {
        let u = unique(keys)?;
        if u.keys.size1()? == 0 {
            return Err(Error::runtime("pooling an empty level"));
        }
        let indices = u.inverse.f_argsort_stable(true, 0, false)?;
        let zero = Tensor::f_zeros([1], (Kind::Int64, keys.device()))?;
        let idx_ptr = Tensor::f_cat(&[zero, u.counts.f_cumsum(0, Kind::Int64)?], 0)?;
        let m = u.keys.size1()?;
        let head = indices.f_index_select(0, &idx_ptr.f_narrow(0, 0, m)?)?;
        Ok(Clusters { keys: u.keys, inverse: u.inverse, indices, idx_ptr, head })
    }

    pub fn len(&self) -> i64 {
        self.head.size()[0]
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Reduce `x [N, C]` per cluster → `[M, C]`.
    pub fn reduce(&self, x: &Tensor, reduce: Reduce) -> Result<Tensor> {
        segment(&x.f_index_select(0, &self.indices)?, &self.idx_ptr, reduce)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn cluster_reductions_match_a_loop_and_max_has_gradients() {
        let keys = Tensor::from_slice(&[7i64, 2, 7, 9, 2, 2]);
        let x = Tensor::from_slice2(&[[1.0f64, -1.], [2., 5.], [3., -4.], [4., 0.], [-5., 6.], [0., 1.]]).set_requires_grad(true);
        let c = Clusters::from_keys(&keys).unwrap();
        assert_eq!(Vec::<i64>::try_from(&c.inverse).unwrap(), vec![1, 0, 1, 2, 0, 0]);
        assert_eq!(Vec::<i64>::try_from(&c.head).unwrap(), vec![1, 0, 3]);
        let mx = c.reduce(&x, Reduce::Max).unwrap();
        let want = Tensor::from_slice2(&[[2.0f64, 6.], [3., -1.], [4., 0.]]);
        assert!(mx.equal(&want));
        let mean = c.reduce(&x.detach(), Reduce::Mean).unwrap();
        assert!((mean - Tensor::from_slice2(&[[-1.0f64, 4.], [2., -2.5], [4., 0.]])).abs().max().double_value(&[]) < 1e-12);
        let sum = c.reduce(&x.detach(), Reduce::Sum).unwrap();
        assert!((sum - Tensor::from_slice2(&[[-3.0f64, 12.], [4., -5.], [4., 0.]])).abs().max().double_value(&[]) < 1e-12);
        mx.sum(Kind::Double).backward();
        let g = x.grad();
        let want_g = Tensor::from_slice2(&[[0.0f64, 1.], [1., 0.], [1., 0.], [1., 1.], [0., 1.], [0., 0.]]);
        assert!(g.equal(&want_g), "{g}");
        let _ = Device::Cpu;
    }
}
