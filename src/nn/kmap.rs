//! Kernel maps of sparse 3-D convolutions (PTv3 §A6, D3): for every kernel offset the (input row,
//! output row) pairs that the convolution multiplies.
//!
//! * Submanifold (`k` odd, stride 1): output sites = input sites; `in = out + δ`, δ ∈ {−r..r}³ in
//!   x-major order (index `(dx+r)·k² + (dy+r)·k + (dz+r)`, the cross-correlation layout of `conv3d`).
//!   Two builders with identical output: a host FxHashMap ([`KmapBackend::Hash`], CPU) and sorted keys +
//!   `searchsorted` on the tensor's device ([`KmapBackend::Sorted`], CUDA). The centre offset is the
//!   identity and is executed without a gather.
//! * Strided (`k`, stride `s`, padding `p`): output cell `o` receives input `i = o·s − p + κ`; the
//!   output set is every `o` reached by an active input (spconv `SparseConv3d`), sorted by key.
//! * Transposed ([`KernelMap::transposed`]): the strided map with inputs and outputs exchanged
//!   (spconv `SparseInverseConv3d` with the same indice key): back to the fine active set.
use crate::error::{Error, Result};
use crate::nn::voxel::{host_keys, pack_keys, packed_delta, unique, unpack_keys, HashIndex, KEY_MARGIN};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// How submanifold kernel maps are built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum KmapBackend {
    /// Hash map on CPU tensors, sorted keys on CUDA tensors.
    #[default]
    Auto,
    /// Host FxHashMap (keys copied to the host, pairs uploaded).
    Hash,
    /// Sorted keys + `searchsorted`, on the tensors' device.
    Sorted,
}

impl KmapBackend {
    pub fn resolve(self, device: Device) -> KmapBackend {
        match (self, device) {
            (KmapBackend::Auto, Device::Cpu) => KmapBackend::Hash,
            (KmapBackend::Auto, _) => KmapBackend::Sorted,
            (b, _) => b,
        }
    }
}

/// Neighbour pairs of one sparse convolution, concatenated over kernel offsets.
#[derive(Debug)]
pub struct KernelMap {
    /// Kernel size (cubic kernels: every axis; otherwise the first axis, see `dims`).
    pub k: usize,
    /// Kernel size per axis; the offsets run axis-0-major over them.
    pub dims: [usize; 3],
    /// Rows of the input / output feature matrices.
    pub n_in: i64,
    pub n_out: i64,
    /// `[P]` int64 input rows, offset-major (offset 0's pairs first).
    pub in_idx: Tensor,
    /// `[P]` int64 output rows.
    pub out_idx: Tensor,
    /// Pairs per kernel offset (`k³` entries).
    pub counts: Vec<i64>,
    /// Submanifold maps: the centre offset (identity, `n_in == n_out`), not listed in the pairs.
    pub identity: Option<usize>,
    /// Cached `[n_out, k³]` neighbour table (im2col execution), built on first use.
    pub table: std::cell::OnceCell<Tensor>,
}

impl KernelMap {
    pub fn volume(&self) -> usize {
        self.dims.iter().product()
    }

    /// Total number of (input, output) products including the identity offset.
    pub fn num_pairs(&self) -> i64 {
        self.counts.iter().sum::<i64>() + if self.identity.is_some() { self.n_out } else { 0 }
    }

    /// Submanifold map of odd kernel `k ≤ 5` over one level (`batch [N]`, local `grid [N,3]`, both int64
    /// on the same device; coordinates in `[0, MAX_LOCAL_COORD]`).
    pub fn submanifold(batch: &Tensor, grid: &Tensor, k: usize, backend: KmapBackend) -> Result<Self> {
        if k.is_multiple_of(2) || k > 2 * KEY_MARGIN as usize + 1 {
            return Err(Error::runtime(format!("submanifold kernel {k} must be odd and at most {}", 2 * KEY_MARGIN + 1)));
        }
        let device = grid.device();
        match backend.resolve(device) {
            KmapBackend::Sorted => Self::submanifold_sorted(batch, grid, k),
            _ => {
                let b: Vec<i64> = Vec::try_from(&batch.f_to_device(Device::Cpu)?)?;
                let g: Vec<[i64; 3]> = rows3(&grid.f_to_device(Device::Cpu)?)?;
                Self::submanifold_hash(&b, &g, k, device)
            }
        }
    }

    /// Hash-map builder on host data; pairs sorted by output row within each offset.
    pub fn submanifold_hash(batch: &[i64], grid: &[[i64; 3]], k: usize, device: Device) -> Result<Self> {
        let keys = host_keys(batch, grid, KEY_MARGIN);
        let index = HashIndex::new(&keys)?;
        let deltas = offsets(k);
        let centre = deltas.len() / 2;
        let per: Vec<(Vec<i64>, Vec<i64>)> = deltas
            .par_iter()
            .enumerate()
            .map(|(kappa, &d)| {
                let (mut ins, mut outs) = (Vec::new(), Vec::new());
                if kappa != centre {
                    let dk = packed_delta(d);
                    for (i, &key) in keys.iter().enumerate() {
                        if let Some(j) = index.get((key as i64 + dk) as u64) {
                            ins.push(j as i64);
                            outs.push(i as i64);
                        }
                    }
                }
                (ins, outs)
            })
            .collect();
        let counts = per.iter().map(|(a, _)| a.len() as i64).collect();
        let ins: Vec<i64> = per.iter().flat_map(|(a, _)| a.iter().copied()).collect();
        let outs: Vec<i64> = per.iter().flat_map(|(_, b)| b.iter().copied()).collect();
        let n = keys.len() as i64;
        Ok(KernelMap {
            k,
            dims: [k; 3],
            n_in: n,
            n_out: n,
            in_idx: Tensor::f_from_slice(&ins)?.f_to_device(device)?,
            out_idx: Tensor::f_from_slice(&outs)?.f_to_device(device)?,
            counts,
            identity: Some(centre),
            table: Default::default(),
        })
    }

    /// Sorted-keys builder on the tensors' device; pairs sorted by output row within each offset.
    pub fn submanifold_sorted(batch: &Tensor, grid: &Tensor, k: usize) -> Result<Self> {
        let keys = pack_keys(batch, grid, KEY_MARGIN)?; // [N]
        let n = keys.size1()?;
        let (skeys, perm) = keys.f_sort_stable(true, 0, false)?;
        if n > 1 {
            let dup = skeys.f_narrow(0, 1, n - 1)?.f_eq_tensor(&skeys.f_narrow(0, 0, n - 1)?)?.f_any()?;
            if dup.f_int64_value(&[])? != 0 {
                return Err(Error::runtime("duplicate voxel keys in a submanifold level"));
            }
        }
        let ar = Tensor::f_arange(n, (Kind::Int64, keys.device()))?;
        let deltas = offsets(k);
        let centre = deltas.len() / 2;
        let (mut ins, mut outs, mut counts) = (Vec::new(), Vec::new(), Vec::new());
        for (kappa, &d) in deltas.iter().enumerate() {
            if kappa == centre || n == 0 {
                counts.push(0);
                continue;
            }
            let q = keys.f_add_scalar(packed_delta(d))?;
            let pos = q.f_searchsorted(&skeys, false, false, "left", None::<Tensor>)?.f_clamp_max(n - 1)?;
            let hit = skeys.f_index_select(0, &pos)?.f_eq_tensor(&q)?;
            let hit_rows = hit.f_nonzero()?.f_view([-1])?;
            ins.push(perm.f_index_select(0, &pos.f_index_select(0, &hit_rows)?)?);
            outs.push(ar.f_index_select(0, &hit_rows)?);
            counts.push(hit_rows.size1()?);
        }
        let cat = |v: &[Tensor]| -> Result<Tensor> {
            if v.is_empty() {
                Ok(Tensor::f_zeros([0], (Kind::Int64, keys.device()))?)
            } else {
                Ok(Tensor::f_cat(v, 0)?)
            }
        };
        Ok(KernelMap {
            k,
            dims: [k; 3],
            n_in: n,
            n_out: n,
            in_idx: cat(&ins)?,
            out_idx: cat(&outs)?,
            counts,
            identity: Some(centre),
            table: Default::default(),
        })
    }

    /// Strided map (kernel `k`, stride `s`, padding `p`). Returns the map and the output level's
    /// `(batch [M], grid [M,3])`, sorted by key. Output coordinates are `≥ 0` (cells at negative `o` are
    /// never produced because inputs are non-negative and `p < k`).
    pub fn strided(batch: &Tensor, grid: &Tensor, k: usize, s: i64, p: i64) -> Result<(Self, Tensor, Tensor)> {
        Self::strided_in(batch, grid, k, s, p, None)
    }

    /// [`Self::strided`] inside a spatial shape, as spconv's `SparseConv3d` computes it: with input
    /// shape `D` per axis the output shape is `(D + 2p − k) / s + 1` and outputs outside it are not
    /// produced (without a shape, an input in the last cells may reach one more output cell).
    pub fn strided_in(
        batch: &Tensor,
        grid: &Tensor,
        k: usize,
        s: i64,
        p: i64,
        in_shape: Option<[i64; 3]>,
    ) -> Result<(Self, Tensor, Tensor)> {
        Self::strided_axes(batch, grid, [k; 3], [s; 3], [p; 3], in_shape)
    }

    /// Strided map with a kernel size, stride and padding per axis (spconv's
    /// `SparseConv3d(kernel_size=(3, 1, 1), stride=(2, 1, 1), padding=(0, 1, 1))` and the like): on
    /// axis `a`, output `o` receives input `i = o·s_a − p_a + κ_a`.
    pub fn strided_axes(
        batch: &Tensor,
        grid: &Tensor,
        k: [usize; 3],
        s: [i64; 3],
        p: [i64; 3],
        in_shape: Option<[i64; 3]>,
    ) -> Result<(Self, Tensor, Tensor)> {
        if (0..3).any(|a| k[a] == 0 || s[a] < 1 || p[a] < 0 || p[a] >= k[a] as i64) {
            return Err(Error::runtime(format!(
                "strided sparse conv needs k ≥ 1, s ≥ 1, 0 ≤ p < k on every axis (k={k:?}, s={s:?}, p={p:?})"
            )));
        }
        let g = grid.f_to_kind(Kind::Int64)?;
        let b = batch.f_to_kind(Kind::Int64)?;
        let device = g.device();
        let on_device = |v: &[i64]| -> Result<Tensor> { Ok(Tensor::f_from_slice(v)?.f_to_device(device)?) };
        let (st, pt) = (on_device(&s)?, on_device(&p)?);
        let (mut ins, mut keys, mut counts) = (Vec::new(), Vec::new(), Vec::new());
        for kappa in boxed(k) {
            let num = g.f_add(&pt)?.f_sub(&on_device(&kappa)?)?; // [N,3] = o·s
            let mut ok = num.f_ge(0)?.f_logical_and(&num.f_remainder_tensor(&st)?.f_eq(0)?)?;
            if let Some(d) = in_shape {
                // o < (D + 2p − k)/s + 1  ⇔  o·s ≤ D + 2p − k (o·s is a multiple of s here).
                let last: Vec<i64> = (0..3).map(|a| d[a] + 2 * p[a] - k[a] as i64).collect();
                ok = ok.f_logical_and(&num.f_le_tensor(&on_device(&last)?)?)?;
            }
            let ok = ok.f_all_dim(1, false)?;
            let rows = ok.f_nonzero()?.f_view([-1])?;
            let o = num.f_index_select(0, &rows)?.f_floor_divide(&st)?;
            keys.push(pack_keys(&b.f_index_select(0, &rows)?, &o, 0)?);
            counts.push(rows.size1()?);
            ins.push(rows);
        }
        let u = unique(&Tensor::f_cat(&keys, 0)?)?;
        let (ob, og) = unpack_keys(&u.keys, 0)?;
        let map = KernelMap {
            k: k[0],
            dims: k,
            n_in: g.size()[0],
            n_out: u.keys.size1()?,
            in_idx: Tensor::f_cat(&ins, 0)?,
            out_idx: u.inverse,
            counts,
            identity: None,
            table: Default::default(),
        };
        Ok((map, ob, og))
    }

    /// The same pairs with inputs and outputs exchanged (transposed / inverse convolution).
    pub fn transposed(&self) -> Result<Self> {
        if self.identity.is_some() {
            // A submanifold map is symmetric up to the offset sign; transposing it is not needed here.
            return Err(Error::runtime("transposing a submanifold kernel map is not supported"));
        }
        Ok(KernelMap {
            k: self.k,
            dims: self.dims,
            n_in: self.n_out,
            n_out: self.n_in,
            in_idx: self.out_idx.shallow_clone(),
            out_idx: self.in_idx.shallow_clone(),
            counts: self.counts.clone(),
            identity: None,
            table: Default::default(),
        })
    }
}

/// Submanifold offsets δ ∈ {−r..r}³, x-major.
pub fn offsets(k: usize) -> Vec<[i64; 3]> {
    let r = (k / 2) as i64;
    cube(k).into_iter().map(|c| [c[0] - r, c[1] - r, c[2] - r]).collect()
}

/// Kernel indices (κ0, κ1, κ2) ∈ {0..k0−1} × {0..k1−1} × {0..k2−1}, axis-0-major.
pub fn boxed(k: [usize; 3]) -> Vec<[i64; 3]> {
    let mut v = Vec::with_capacity(k.iter().product());
    for a in 0..k[0] as i64 {
        for b in 0..k[1] as i64 {
            for c in 0..k[2] as i64 {
                v.push([a, b, c]);
            }
        }
    }
    v
}

/// Kernel indices (κx, κy, κz) ∈ {0..k−1}³, x-major.
pub fn cube(k: usize) -> Vec<[i64; 3]> {
    let k = k as i64;
    let mut v = Vec::with_capacity((k * k * k) as usize);
    for x in 0..k {
        for y in 0..k {
            for z in 0..k {
                v.push([x, y, z]);
            }
        }
    }
    v
}

/// Rows of an `[N,3]` integer tensor on the host.
pub fn rows3(t: &Tensor) -> Result<Vec<[i64; 3]>> {
    let flat: Vec<i64> = Vec::try_from(&t.f_to_kind(Kind::Int64)?.f_contiguous()?.f_view([-1])?)?;
    Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    pub(crate) fn random_sites(rng: &mut Rng, n: usize, extent: i64, batches: i64) -> (Vec<i64>, Vec<[i64; 3]>) {
        let mut seen = std::collections::HashSet::new();
        let (mut b, mut g) = (Vec::new(), Vec::new());
        while b.len() < n {
            let c = [rng.below(extent as u64) as i64, rng.below(extent as u64) as i64, rng.below(extent as u64) as i64];
            let bi = rng.below(batches as u64) as i64;
            if seen.insert((bi, c)) {
                b.push(bi);
                g.push(c);
            }
        }
        (b, g)
    }

    #[test]
    fn hash_and_sorted_builders_give_identical_pairs() {
        let mut rng = Rng::new(5);
        let (b, g) = random_sites(&mut rng, 400, 10, 2);
        let bt = Tensor::from_slice(&b);
        let gt = Tensor::from_slice2(&g);
        for k in [3, 5] {
            let h = KernelMap::submanifold(&bt, &gt, k, KmapBackend::Hash).unwrap();
            let s = KernelMap::submanifold(&bt, &gt, k, KmapBackend::Sorted).unwrap();
            assert_eq!(h.counts, s.counts);
            assert!(h.in_idx.equal(&s.in_idx) && h.out_idx.equal(&s.out_idx));
            // Brute force: count neighbours.
            let mut want = 0i64;
            let r = (k / 2) as i64;
            for i in 0..g.len() {
                for j in 0..g.len() {
                    if i != j && b[i] == b[j] && (0..3).all(|a| (g[i][a] - g[j][a]).abs() <= r) {
                        want += 1;
                    }
                }
            }
            assert_eq!(h.counts.iter().sum::<i64>(), want);
        }
        assert!(KernelMap::submanifold(&bt, &gt, 4, KmapBackend::Hash).is_err());
    }

    #[test]
    fn strided_pairs_satisfy_the_conv_relation() {
        let mut rng = Rng::new(6);
        let (b, g) = random_sites(&mut rng, 100, 9, 2);
        let (map, ob, og) = KernelMap::strided(&Tensor::from_slice(&b), &Tensor::from_slice2(&g), 3, 2, 1).unwrap();
        let ob: Vec<i64> = Vec::try_from(&ob).unwrap();
        let og = rows3(&og).unwrap();
        let ins: Vec<i64> = Vec::try_from(&map.in_idx).unwrap();
        let outs: Vec<i64> = Vec::try_from(&map.out_idx).unwrap();
        let mut start = 0usize;
        for (kappa, c) in cube(3).into_iter().zip(&map.counts) {
            for t in start..start + *c as usize {
                let (i, o) = (ins[t] as usize, outs[t] as usize);
                assert_eq!(b[i], ob[o]);
                for a in 0..3 {
                    assert_eq!(g[i][a], og[o][a] * 2 - 1 + kappa[a]);
                }
            }
            start += *c as usize;
        }
        // k2 s2: every input has exactly one parent.
        let (m2, _, og2) = KernelMap::strided(&Tensor::from_slice(&b), &Tensor::from_slice2(&g), 2, 2, 0).unwrap();
        assert_eq!(m2.counts.iter().sum::<i64>(), b.len() as i64);
        let mut parents: Vec<(i64, [i64; 3])> =
            b.iter().zip(&g).map(|(&bi, c)| (bi, [c[0] >> 1, c[1] >> 1, c[2] >> 1])).collect();
        parents.sort();
        parents.dedup();
        assert_eq!(og2.size()[0], parents.len() as i64);
        let t = m2.transposed().unwrap();
        assert_eq!((t.n_in, t.n_out), (m2.n_out, m2.n_in));
    }
}
