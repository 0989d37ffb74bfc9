//! Space-filling-curve serialization of voxel grids (PTv3 §A2, D2): z-order, z-trans, Hilbert and
//! Hilbert-trans 64-bit codes with the batch index in the high bits, their argsort order and inverse, and
//! the per-forward random shuffle of the order rows.
//!
//! Codes are computed in Rust (rayon) on host coordinates; orders are sorted on the tensor's device.
//! Property used by pooling: for every curve, `code >> 3` equals the code of the parent cell
//! `grid >> 1` at `depth - 1` (tested below), so pooled levels shift codes instead of re-encoding.
use crate::error::{Error, Result};
use crate::util::rng::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// One space-filling curve. YAML names follow Pointcept (`z`, `z-trans`, `hilbert`, `hilbert-trans`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Curve {
    #[serde(rename = "z")]
    Z,
    #[serde(rename = "z-trans")]
    ZTrans,
    #[serde(rename = "hilbert")]
    Hilbert,
    #[serde(rename = "hilbert-trans")]
    HilbertTrans,
}

impl Curve {
    /// Pointcept's default order list for outdoor data.
    pub const ALL: [Curve; 4] = [Curve::Z, Curve::ZTrans, Curve::Hilbert, Curve::HilbertTrans];

    /// Code of one cell (coordinates in `[0, 2^depth)`), without the batch prefix.
    #[inline]
    pub fn encode(self, x: u64, y: u64, z: u64, depth: u32) -> u64 {
        match self {
            Curve::Z => z_order(x, y, z, depth),
            Curve::ZTrans => z_order(y, x, z, depth),
            Curve::Hilbert => hilbert(x, y, z, depth),
            Curve::HilbertTrans => hilbert(y, x, z, depth),
        }
    }
}

/// Morton interleave with the first argument most significant in each bit triplet:
/// `Σ_i a_i << (3i+2) | b_i << (3i+1) | c_i << 3i`.
#[inline]
pub fn z_order(a: u64, b: u64, c: u64, depth: u32) -> u64 {
    let mut code = 0u64;
    for i in 0..depth {
        code |= ((a >> i) & 1) << (3 * i + 2) | ((b >> i) & 1) << (3 * i + 1) | ((c >> i) & 1) << (3 * i);
    }
    code
}

/// Hilbert code (Skilling's transpose algorithm, 3 dims, dim 0 = first argument), the word-level form
/// of the bit procedure of §A2: for each bit plane from the MSB, for each dim, either invert the lower
/// bits of dim 0 or exchange the lower bits of dim 0 and dim d; then interleave (dim 0 most significant)
/// and convert the Gray code to binary with a prefix XOR from the MSB.
#[inline]
pub fn hilbert(a: u64, b: u64, c: u64, depth: u32) -> u64 {
    if depth == 0 {
        return 0;
    }
    let mut x = [a, b, c];
    let mut q = 1u64 << (depth - 1);
    while q > 1 {
        let p = q - 1;
        for d in 0..3 {
            if x[d] & q != 0 {
                x[0] ^= p;
            } else {
                let t = (x[0] ^ x[d]) & p;
                x[0] ^= t;
                x[d] ^= t;
            }
        }
        q >>= 1;
    }
    let mut h = z_order(x[0], x[1], x[2], depth);
    // Gray → binary: h[k] = XOR of all bits at or above k.
    let mut shift = 1;
    while shift < 64 {
        h ^= h >> shift;
        shift <<= 1;
    }
    h
}

/// `int.bit_length()` of Python.
#[inline]
pub fn bit_length(v: u64) -> u32 {
    64 - v.leading_zeros()
}

/// Serialization depth as Pointcept computes it: `bit_length(max(grid) + 1)` over all axes (Pointcept
/// takes the maximum over the whole batch; [`Serialization::encode`] takes it per sample).
pub fn depth_for(max_coord: u64) -> u32 {
    bit_length(max_coord + 1)
}

/// Batched codes for one curve: `(batch << 3·depth) | curve(grid, depths[batch])`. Grid coordinates
/// must be non-negative and below `2^depths[batch]`, every sample depth at most `depth`, and
/// `3·depth + bit_length(B) ≤ 63` (checked by the caller).
pub fn encode_batch(curve: Curve, grid: &[[i64; 3]], batch: &[i64], depths: &[u32], depth: u32) -> Vec<i64> {
    grid.par_iter()
        .zip(batch.par_iter())
        .map(|(g, &b)| {
            (((b as u64) << (3 * depth)) | curve.encode(g[0] as u64, g[1] as u64, g[2] as u64, depths[b as usize])) as i64
        })
        .collect()
}

/// Codes, orders and inverses of the curves of one grid level (rows = curves, after the shuffle).
#[derive(Debug)]
pub struct Serialization {
    /// `[R, N]` int64: batch-prefixed codes, one row per curve.
    pub code: Tensor,
    /// `[R, N]` int64: `order[r][j]` = index of the point at sorted position `j` of curve `r`.
    pub order: Tensor,
    /// `[R, N]` int64: `inverse[r][order[r][j]] = j`.
    pub inverse: Tensor,
    /// Bits per axis of the codes (decreases by one per pooling).
    pub depth: u32,
    /// The curve of each row (after shuffling).
    pub curves: Vec<Curve>,
}

impl Serialization {
    /// Encode `curves` for host grid coordinates (non-negative) and batch indices, shuffle the rows with
    /// `rng` when given, and sort on `device`.
    pub fn encode(
        grid: &[[i64; 3]],
        batch: &[i64],
        num_samples: usize,
        curves: &[Curve],
        rng: Option<&mut Rng>,
        device: Device,
    ) -> Result<Self> {
        if grid.len() != batch.len() {
            return Err(Error::runtime(format!("serialization: {} grid rows but {} batch indices", grid.len(), batch.len())));
        }
        if curves.is_empty() {
            return Err(Error::config("model.orders", "at least one serialization order is needed"));
        }
        // Each sample's depth from its own extent, so that a sample's codes (and so its patches) do not
        // depend on the samples it is batched with; the batch prefix sits above the deepest sample.
        let mut max = vec![0i64; num_samples.max(1)];
        for (g, &b) in grid.iter().zip(batch) {
            let m = max.get_mut(b as usize).ok_or_else(|| {
                Error::runtime(format!("serialization: sample index {b} with {num_samples} samples"))
            })?;
            for &v in g {
                if v < 0 {
                    return Err(Error::runtime(format!("serialization: negative grid coordinate {g:?}")));
                }
                *m = (*m).max(v);
            }
        }
        let depths: Vec<u32> = max.iter().map(|&m| depth_for(m as u64)).collect();
        let depth = depths.iter().copied().max().unwrap_or(1);
        if depth > 16 || 3 * depth + bit_length(num_samples as u64) > 63 {
            let m = max.iter().max().copied().unwrap_or(0);
            return Err(Error::runtime(format!(
                "serialization: depth {depth} with {num_samples} samples does not fit 63 bits (max grid coordinate {m})"
            )));
        }
        let mut curves = curves.to_vec();
        if let Some(r) = rng {
            r.shuffle(&mut curves);
        }
        let n = grid.len() as i64;
        let mut all = Vec::with_capacity(curves.len() * grid.len());
        for &c in &curves {
            all.extend(encode_batch(c, grid, batch, &depths, depth));
        }
        let code = Tensor::f_from_slice(&all)?.f_view([curves.len() as i64, n])?.f_to_device(device)?;
        Self::from_codes(code, depth, curves)
    }

    /// Orders and inverses of given code rows (used after pooling: `code >> 3`).
    pub fn from_codes(code: Tensor, depth: u32, curves: Vec<Curve>) -> Result<Self> {
        let (order, inverse) = order_and_inverse(&code)?;
        Ok(Serialization { code, order, inverse, depth, curves })
    }

    /// Apply a random permutation to the rows (Pointcept's `shuffle_orders`).
    pub fn shuffled(self, rng: &mut Rng) -> Result<Self> {
        let perm = rng.permutation(self.curves.len());
        self.permuted(&perm)
    }

    /// Reorder the rows: new row `j` is old row `perm[j]` (`perm` a permutation of `0..rows`).
    pub fn permuted(self, perm: &[usize]) -> Result<Self> {
        let mut seen = vec![false; self.curves.len()];
        if perm.len() != seen.len() || !perm.iter().all(|&i| i < seen.len() && !std::mem::replace(&mut seen[i], true)) {
            return Err(Error::runtime(format!("{perm:?} is not a permutation of the {} curve rows", seen.len())));
        }
        let perm: Vec<i64> = perm.iter().map(|&i| i as i64).collect();
        let idx = Tensor::f_from_slice(&perm)?.f_to_device(self.code.device())?;
        let curves = perm.iter().map(|&i| self.curves[i as usize]).collect();
        Ok(Serialization {
            code: self.code.f_index_select(0, &idx)?,
            order: self.order.f_index_select(0, &idx)?,
            inverse: self.inverse.f_index_select(0, &idx)?,
            depth: self.depth,
            curves,
        })
    }

    pub fn rows(&self) -> usize {
        self.curves.len()
    }
}

/// `order = argsort(code, dim 1)` (stable) and `inverse[r][order[r][j]] = j`.
pub fn order_and_inverse(code: &Tensor) -> Result<(Tensor, Tensor)> {
    let order = code.f_argsort_stable(true, 1, false)?;
    let (r, n) = code.size2()?;
    let ar = Tensor::f_arange(n, (Kind::Int64, code.device()))?.f_expand([r, n], false)?;
    let inverse = order.f_zeros_like()?.f_scatter(1, &order, &ar)?;
    Ok((order, inverse))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_test_vectors_depth_12() {
        let cases: [([u64; 3], [u64; 4]); 6] = [
            ([1, 0, 0], [4, 2, 1, 7]),
            ([0, 1, 0], [2, 4, 7, 1]),
            ([0, 0, 1], [1, 1, 3, 3]),
            ([5, 9, 3], [1295, 2191, 3801, 765]),
            ([1234, 2345, 77], [21518173795, 36579453525, 33414683002, 66063669336]),
            ([4095, 4095, 4095], [68719476735, 68719476735, 49085340525, 49085340525]),
        ];
        for (p, want) in cases {
            for (c, w) in Curve::ALL.iter().zip(want) {
                assert_eq!(c.encode(p[0], p[1], p[2], 12), w, "{c:?} {p:?}");
            }
        }
    }

    #[test]
    fn parent_code_is_code_shifted_by_three() {
        let mut rng = Rng::new(3);
        for &c in &Curve::ALL {
            for depth in [2u32, 5, 12] {
                for _ in 0..300 {
                    let p: Vec<u64> = (0..3).map(|_| rng.below(1 << depth)).collect();
                    let code = c.encode(p[0], p[1], p[2], depth);
                    let parent = c.encode(p[0] >> 1, p[1] >> 1, p[2] >> 1, depth - 1);
                    assert_eq!(code >> 3, parent, "{c:?} depth {depth} {p:?}");
                }
            }
        }
    }

    #[test]
    fn hilbert_is_a_unit_step_path_and_bijective() {
        for &c in &[Curve::Hilbert, Curve::HilbertTrans] {
            let mut cells = vec![[0u64; 3]; 512];
            let mut seen = vec![false; 512];
            for x in 0..8 {
                for y in 0..8 {
                    for z in 0..8 {
                        let h = c.encode(x, y, z, 3) as usize;
                        assert!(!seen[h]);
                        seen[h] = true;
                        cells[h] = [x, y, z];
                    }
                }
            }
            for w in cells.windows(2) {
                let d: u64 = (0..3).map(|a| w[0][a].abs_diff(w[1][a])).sum();
                assert_eq!(d, 1, "{c:?} {w:?}");
            }
        }
    }

    /// A sample's order does not depend on what it is batched with: sample 1 alone (its own depth
    /// 3) and beside a larger sample 0 (depth 4) sorts its cells the same way on every curve.
    #[test]
    fn a_sample_orders_its_cells_alike_alone_and_in_a_batch() {
        let small = vec![[3i64, 1, 0], [1, 2, 3], [0, 0, 0], [5, 0, 2], [2, 5, 1]];
        let alone = Serialization::encode(&small, &[0; 5], 1, &Curve::ALL, None, Device::Cpu).unwrap();
        let mut grid = vec![[7i64, 7, 7], [0, 0, 0]];
        grid.extend(&small);
        let batch = [0i64, 0, 1, 1, 1, 1, 1];
        let both = Serialization::encode(&grid, &batch, 2, &Curve::ALL, None, Device::Cpu).unwrap();
        for r in 0..4 {
            let a: Vec<i64> = Vec::try_from(alone.order.get(r)).unwrap();
            let b: Vec<i64> = Vec::try_from(both.order.get(r)).unwrap();
            let b1: Vec<i64> = b.iter().filter(|&&i| i >= 2).map(|&i| i - 2).collect();
            assert_eq!(a, b1, "curve {:?}", alone.curves[r as usize]);
        }
    }

    #[test]
    fn batch_prefix_orders_samples_contiguously_and_inverse_inverts() {
        let grid = vec![[3i64, 1, 0], [0, 0, 0], [7, 7, 7], [1, 2, 3], [0, 0, 0], [5, 0, 2]];
        let batch = vec![1i64, 0, 0, 1, 1, 0];
        let mut rng = Rng::new(9);
        let s = Serialization::encode(&grid, &batch, 2, &Curve::ALL, Some(&mut rng), Device::Cpu).unwrap();
        // Sample 0 reaches 7: bit_length(7 + 1) = 4; sample 1 reaches 5: bit_length(6) = 3.
        assert_eq!(s.depth, 4);
        let depth_of = [4u32, 3];
        let mut sorted_curves = s.curves.clone();
        sorted_curves.sort_by_key(|c| Curve::ALL.iter().position(|x| x == c));
        assert_eq!(sorted_curves, Curve::ALL.to_vec());
        for r in 0..4 {
            let order: Vec<i64> = Vec::try_from(s.order.get(r)).unwrap();
            let inv: Vec<i64> = Vec::try_from(s.inverse.get(r)).unwrap();
            let code: Vec<i64> = Vec::try_from(s.code.get(r)).unwrap();
            let bs: Vec<i64> = order.iter().map(|&i| batch[i as usize]).collect();
            assert_eq!(bs, vec![0, 0, 0, 1, 1, 1]);
            for j in 0..6 {
                assert_eq!(inv[order[j] as usize], j as i64);
                let g = grid[j];
                assert_eq!(
                    code[j],
                    ((batch[j] as u64) << 12
                        | s.curves[r as usize].encode(g[0] as u64, g[1] as u64, g[2] as u64, depth_of[batch[j] as usize]))
                        as i64
                );
            }
        }
        // Same seed, same shuffle.
        let mut rng2 = Rng::new(9);
        let s2 = Serialization::encode(&grid, &batch, 2, &Curve::ALL, Some(&mut rng2), Device::Cpu).unwrap();
        assert_eq!(s.curves, s2.curves);
        assert!(Serialization::encode(&[[-1, 0, 0]], &[0], 1, &Curve::ALL, None, Device::Cpu).is_err());
        // A given permutation reorders rows (new row j = old row perm[j]); anything else is refused.
        let p = s2.permuted(&[2, 0, 3, 1]).unwrap();
        assert_eq!(p.curves, vec![s.curves[2], s.curves[0], s.curves[3], s.curves[1]]);
        assert!(p.code.get(0).equal(&s.code.get(2)) && p.order.get(3).equal(&s.order.get(1)));
        for bad in [&[0usize, 0, 1, 2][..], &[0, 1, 2], &[0, 1, 2, 4]] {
            let s3 = Serialization::encode(&grid, &batch, 2, &Curve::ALL, None, Device::Cpu).unwrap();
            assert!(s3.permuted(bad).is_err(), "{bad:?}");
        }
    }
}
