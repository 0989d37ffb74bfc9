//! Sparse 3-D convolution executed from a [`KernelMap`] as gather → GEMM → scatter-add (§D4):
//! `out[o] += in[i] · W_κ` for every pair (i, o) of offset κ. Built from `index_select`, `matmul` and
//! `index_add`, so autograd gives input and weight gradients for free.
//!
//! Weights are stored as `kernel [k³, C_in, C_out]` (offset-major, see [`crate::nn::kmap`] for the
//! offset order). [`kernel_to_spconv`] / [`kernel_from_spconv`] convert to spconv-2.x's
//! `[C_out, kx, ky, kz, C_in]`; [`kernel_to_dense`] to `conv3d`'s `[C_out, C_in, kx, ky, kz]`. Offsets
//! follow the cross-correlation convention of `conv3d` (no kernel flip), which is spconv 2.3.8's
//! (spec open point 3, settled by the `spconv_ops` reference fixture: `tests/reference_fixtures.rs`
//! reproduces its SubMConv3d, strided SparseConv3d and SparseInverseConv3d outputs to ≤ 1e-5).
use crate::error::{Error, Result};
use crate::nn::kmap::KernelMap;
use crate::nn::layers::{init_bias, init_weight, WeightInit};
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Tensor};

#[derive(Debug)]
pub struct SparseConv3d {
    /// `[k³, C_in, C_out]`.
    pub kernel: Tensor,
    /// `[C_out]`.
    pub bias: Option<Tensor>,
    pub k: usize,
    pub c_in: i64,
    pub c_out: i64,
    pub exec: ExecPolicy,
}

impl SparseConv3d {
    /// Variables `kernel` and (optionally) `bias` under `p`; spconv's default init uses
    /// fan_in = C_in·k³.
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64, k: usize, bias: bool, init: WeightInit) -> Result<Self> {
        let vol = (k * k * k) as i64;
        let fan_in = c_in * vol;
        let kernel = init_weight(p, "kernel", &[vol, c_in, c_out], fan_in, init)?;
        let bias = if bias { Some(init_bias(p, "bias", &[c_out], fan_in, init)?) } else { None };
        Ok(SparseConv3d { kernel, bias, k, c_in, c_out, exec: ExecPolicy::Auto })
    }

    pub fn with_exec(mut self, exec: ExecPolicy) -> Self {
        self.exec = exec;
        self
    }

    /// `x [map.n_in, C_in] → [map.n_out, C_out]`.
    pub fn forward(&self, x: &Tensor, map: &KernelMap) -> Result<Tensor> {
        apply_kernel_with(x, &self.kernel, self.bias.as_ref(), map, self.exec)
    }
}

/// Execute one sparse convolution with an explicit `kernel [k³, C_in, C_out]` (automatic execution).
pub fn apply_kernel(x: &Tensor, kernel: &Tensor, bias: Option<&Tensor>, map: &KernelMap) -> Result<Tensor> {
    apply_kernel_with(x, kernel, bias, map, ExecPolicy::Auto)
}

pub fn apply_kernel_with(
    x: &Tensor,
    kernel: &Tensor,
    bias: Option<&Tensor>,
    map: &KernelMap,
    policy: ExecPolicy,
) -> Result<Tensor> {
    let c_in = x.size().get(1).copied().unwrap_or(0);
    match policy.choose(map, c_in, x.device()) {
        Exec::Pairs => apply_pairs(x, kernel, bias, map),
        Exec::Im2col => apply_im2col(x, kernel, bias, map),
    }
}

/// How a sparse convolution is executed. Both give the same result (tested); they differ in cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exec {
    /// One `[P_κ, C_in] × [C_in, C_out]` GEMM per offset on the gathered pairs, one `index_add`.
    /// Memory ∝ number of pairs.
    Pairs,
    /// Neighbour table `[N_out, k³]` (missing → a zero row), one gather to `[N_out, k³·C_in]` and one
    /// GEMM with `[k³·C_in, C_out]`. Spends FLOPs on empty offsets but avoids per-offset launches and
    /// the scatter (backward is one gather-scatter). Memory ∝ `N_out·k³·C_in`.
    Im2col,
}

/// Execution choice (config `model.spconv_exec`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExecPolicy {
    /// CPU: pairs. LiDAR grids fill only a few of a kernel's offsets (`KernelMap::num_pairs` against
    /// `N · k³`), so im2col spends most of its FLOPs and memory traffic on zero rows;
    /// `benches/ptv3.rs --spconv-exec pairs|im2col` compares the two (on the real nuScenes sweep and
    /// the procedural scan, pairs gave the faster forward: issue 12 note). CUDA: im2col while the
    /// column matrix stays under 2^26 elements, pairs above (memory); not yet measured on a GPU.
    #[default]
    Auto,
    Pairs,
    Im2col,
}

impl ExecPolicy {
    pub fn choose(self, map: &KernelMap, c_in: i64, device: Device) -> Exec {
        match self {
            ExecPolicy::Pairs => Exec::Pairs,
            ExecPolicy::Im2col => Exec::Im2col,
            ExecPolicy::Auto if device == Device::Cpu => Exec::Pairs,
            ExecPolicy::Auto => {
                if map.n_out * map.volume() as i64 * c_in <= 1 << 26 {
                    Exec::Im2col
                } else {
                    Exec::Pairs
                }
            }
        }
    }
}

/// Neighbour table `[n_out, k³]` of a map: input row per (output, offset), `n_in` where absent.
/// Built once per map (cached on it).
pub fn neighbour_table(map: &KernelMap) -> Result<Tensor> {
    if let Some(t) = map.table.get() {
        return Ok(t.shallow_clone());
    }
    let t = build_neighbour_table(map)?;
    let _ = map.table.set(t.shallow_clone());
    Ok(t)
}

fn build_neighbour_table(map: &KernelMap) -> Result<Tensor> {
    let vol = map.volume() as i64;
    let dev = map.in_idx.device();
    let mut table = Tensor::f_full([map.n_out * vol], map.n_in, (tch::Kind::Int64, dev))?;
    let mut kappa = Vec::with_capacity(map.in_idx.size()[0] as usize);
    for (k, &c) in map.counts.iter().enumerate() {
        kappa.extend(std::iter::repeat_n(k as i64, c as usize));
    }
    let kappa = Tensor::f_from_slice(&kappa)?.f_to_device(dev)?;
    let flat = map.out_idx.f_mul_scalar(vol)?.f_add(&kappa)?;
    let _ = table.f_index_copy_(0, &flat, &map.in_idx)?;
    if let Some(c) = map.identity {
        let ar = Tensor::f_arange(map.n_out, (tch::Kind::Int64, dev))?;
        let _ = table.f_index_copy_(0, &ar.f_mul_scalar(vol)?.f_add_scalar(c as i64)?, &ar)?;
    }
    Ok(table.f_view([map.n_out, vol])?)
}

/// Im2col execution (see [`Exec::Im2col`]).
pub fn apply_im2col(x: &Tensor, kernel: &Tensor, bias: Option<&Tensor>, map: &KernelMap) -> Result<Tensor> {
    let (n, c_in) = x.size2()?;
    let (vol, kc_in, c_out) = kernel.size3()?;
    if vol != map.volume() as i64 || kc_in != c_in || n != map.n_in {
        return Err(Error::runtime(format!(
            "sparse conv: input [{n}, {c_in}], kernel [{vol}, {kc_in}, {c_out}], map k={} n_in={}",
            map.k, map.n_in
        )));
    }
    let table = neighbour_table(map)?; // [N_out, k³]
    let zero = Tensor::f_zeros([1, c_in], (x.kind(), x.device()))?;
    let xp = Tensor::f_cat(&[x.shallow_clone(), zero], 0)?; // [N_in + 1, C_in]
    let cols = xp.f_index_select(0, &table.f_view([-1])?)?.f_view([map.n_out, vol * c_in])?; // [N_out, k³·C_in]
    let mut out = cols.f_matmul(&kernel.f_reshape([vol * c_in, c_out])?)?; // [N_out, C_out]
    if let Some(b) = bias {
        out = out.f_add(b)?;
    }
    Ok(out)
}

/// Pairs execution (see [`Exec::Pairs`]).
pub fn apply_pairs(x: &Tensor, kernel: &Tensor, bias: Option<&Tensor>, map: &KernelMap) -> Result<Tensor> {
    let (n, c_in) = x.size2()?;
    let (vol, kc_in, c_out) = kernel.size3()?;
    if vol != map.volume() as i64 || kc_in != c_in || n != map.n_in {
        return Err(Error::runtime(format!(
            "sparse conv: input [{n}, {c_in}], kernel [{vol}, {kc_in}, {c_out}], map k={} n_in={}",
            map.k, map.n_in
        )));
    }
    // One split and one unbind rather than a narrow / select per offset: their backward nodes
    // concatenate the offsets' gradients once, where per-offset narrows would each fill a zero
    // tensor of the whole gathered matrix (k³ × P × C_in).
    let gathered = x.f_index_select(0, &map.in_idx)?; // [P, C_in]
    let chunks = gathered.f_split_with_sizes(&map.counts, 0)?; // k³ × [P_κ, C_in]
    let weights = kernel.f_unbind(0)?; // k³ × [C_in, C_out]
    let mut parts = Vec::new();
    for (kappa, &c) in map.counts.iter().enumerate() {
        if c > 0 {
            parts.push(chunks[kappa].f_matmul(&weights[kappa])?); // [c, C_out]
        }
    }
    let base = match map.identity {
        Some(centre) => x.f_matmul(&weights[centre])?, // [N, C_out]
        None => {
            let kind = parts.first().map(|t| t.kind()).unwrap_or(x.kind());
            Tensor::f_zeros([map.n_out, c_out], (kind, x.device()))?
        }
    };
    let mut out = if parts.is_empty() {
        base
    } else {
        let src = Tensor::f_cat(&parts, 0)?;
        base.f_index_add(0, &map.out_idx, &src.f_to_kind(base.kind())?)?
    };
    if let Some(b) = bias {
        out = out.f_add(b)?;
    }
    Ok(out)
}

/// `[k³, C_in, C_out] → [C_out, kx, ky, kz, C_in]` (spconv 2.x layout).
pub fn kernel_to_spconv(kernel: &Tensor, k: usize) -> Result<Tensor> {
    let (_, c_in, c_out) = kernel.size3()?;
    let k = k as i64;
    Ok(kernel.f_view([k, k, k, c_in, c_out])?.f_permute([4, 0, 1, 2, 3])?.f_contiguous()?)
}

/// `[C_out, k0, k1, k2, C_in] → [k0·k1·k2, C_in, C_out]` (offsets axis-0-major, as
/// [`crate::nn::kmap::boxed`]; cubic kernels as [`crate::nn::kmap::cube`]).
pub fn kernel_from_spconv(w: &Tensor) -> Result<Tensor> {
    let s = w.size();
    if s.len() != 5 {
        return Err(Error::runtime(format!("spconv weight must be [out, k0, k1, k2, in], got {s:?}")));
    }
    Ok(w.f_permute([1, 2, 3, 4, 0])?.f_contiguous()?.f_view([s[1] * s[2] * s[3], s[4], s[0]])?)
}

/// `[k³, C_in, C_out] → [C_out, C_in, kx, ky, kz]` (`conv3d` layout).
pub fn kernel_to_dense(kernel: &Tensor, k: usize) -> Result<Tensor> {
    let (_, c_in, c_out) = kernel.size3()?;
    let k = k as i64;
    Ok(kernel.f_view([k, k, k, c_in, c_out])?.f_permute([4, 3, 0, 1, 2])?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kmap::{KernelMap, KmapBackend};
    use crate::util::rng::Rng;
    use tch::{Device, Kind};

    /// Dense `[1, C, D, D, D]` grid from sparse rows (batch 0 only).
    fn scatter_dense(feat: &Tensor, grid: &[[i64; 3]], d: i64) -> Tensor {
        let c = feat.size()[1];
        let flat: Vec<i64> = grid.iter().map(|g| (g[0] * d + g[1]) * d + g[2]).collect();
        let idx = Tensor::from_slice(&flat);
        let dense = Tensor::zeros([d * d * d, c], (Kind::Double, Device::Cpu)).index_add(0, &idx, feat);
        dense.transpose(0, 1).reshape([1, c, d, d, d])
    }
    fn gather_dense(dense: &Tensor, grid: &[[i64; 3]]) -> Tensor {
        let s = dense.size();
        let (c, d) = (s[1], s[2]);
        let flat: Vec<i64> = grid.iter().map(|g| (g[0] * d + g[1]) * d + g[2]).collect();
        dense.reshape([c, -1]).transpose(0, 1).index_select(0, &Tensor::from_slice(&flat))
    }
    fn all_sites(d: i64) -> Vec<[i64; 3]> {
        crate::nn::kmap::cube(d as usize)
    }
    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn submanifold_equals_dense_conv3d_values_and_gradients() {
        tch::manual_seed(0);
        let d = 5i64;
        for k in [3usize, 5] {
            let grid = all_sites(d);
            let n = grid.len() as i64;
            let (c_in, c_out) = (3i64, 4i64);
            let vol = (k * k * k) as i64;
            let x = Tensor::randn([n, c_in], (Kind::Double, Device::Cpu)).set_requires_grad(true);
            let w = Tensor::randn([vol, c_in, c_out], (Kind::Double, Device::Cpu)).set_requires_grad(true);
            let bias = Tensor::randn([c_out], (Kind::Double, Device::Cpu));
            let map = KernelMap::submanifold_hash(&vec![0; grid.len()], &grid, k, Device::Cpu).unwrap();
            let probe = Tensor::randn([n, c_out], (Kind::Double, Device::Cpu));
            for policy in [ExecPolicy::Pairs, ExecPolicy::Im2col] {
                let x = x.detach().set_requires_grad(true);
                let w = w.detach().set_requires_grad(true);
                let y = apply_kernel_with(&x, &w, Some(&bias), &map, policy).unwrap();
                (&y * &probe).sum(Kind::Double).backward();
                let (gx, gw) = (x.grad(), w.grad());

                let x2 = x.detach().set_requires_grad(true);
                let w2 = w.detach().set_requires_grad(true);
                let dense = scatter_dense(&x2, &grid, d);
                let r = (k / 2) as i64;
                let yd = dense.conv3d(&kernel_to_dense(&w2, k).unwrap(), Some(&bias), [1, 1, 1], [r, r, r], [1, 1, 1], 1);
                let y2 = gather_dense(&yd, &grid);
                (&y2 * &probe).sum(Kind::Double).backward();
                assert!(max_diff(&y, &y2) < 1e-9, "k{k} values");
                assert!(max_diff(&gx, &x2.grad()) < 1e-9, "k{k} input grad");
                assert!(max_diff(&gw, &w2.grad()) < 1e-9, "k{k} weight grad");
            }
        }
    }

    #[test]
    fn submanifold_equals_masked_dense_conv_on_random_sparse_grid() {
        tch::manual_seed(1);
        let mut rng = Rng::new(2);
        let d = 8i64;
        let mut grid: Vec<[i64; 3]> = all_sites(d).into_iter().filter(|_| rng.uniform() < 0.3).collect();
        rng.shuffle(&mut grid);
        let n = grid.len() as i64;
        let x = Tensor::randn([n, 2], (Kind::Double, Device::Cpu));
        let w = Tensor::randn([27, 2, 3], (Kind::Double, Device::Cpu));
        for backend in [KmapBackend::Hash, KmapBackend::Sorted] {
            let map =
                KernelMap::submanifold(&Tensor::zeros([n], (Kind::Int64, Device::Cpu)), &Tensor::from_slice2(&grid), 3, backend)
                    .unwrap();
            let yd = scatter_dense(&x, &grid, d).conv3d(
                &kernel_to_dense(&w, 3).unwrap(),
                None::<Tensor>,
                [1, 1, 1],
                [1, 1, 1],
                [1, 1, 1],
                1,
            );
            for policy in [ExecPolicy::Pairs, ExecPolicy::Im2col] {
                let y = apply_kernel_with(&x, &w, None, &map, policy).unwrap();
                assert!(max_diff(&y, &gather_dense(&yd, &grid)) < 1e-9, "{backend:?} {policy:?}");
            }
        }
    }

    #[test]
    fn strided_and_transposed_equal_dense_conv() {
        tch::manual_seed(3);
        let mut rng = Rng::new(4);
        let d = 10i64;
        // Active sites away from the upper border so the dense output covers every sparse output.
        let grid: Vec<[i64; 3]> = crate::nn::kmap::cube(8).into_iter().filter(|_| rng.uniform() < 0.25).collect();
        let n = grid.len() as i64;
        let x = Tensor::randn([n, 3], (Kind::Double, Device::Cpu)).set_requires_grad(true);
        for (k, s, p) in [(3usize, 2i64, 1i64), (2, 2, 0)] {
            let vol = (k * k * k) as i64;
            let w = Tensor::randn([vol, 3, 2], (Kind::Double, Device::Cpu)).set_requires_grad(true);
            let (map, _ob, og) =
                KernelMap::strided(&Tensor::zeros([n], (Kind::Int64, Device::Cpu)), &Tensor::from_slice2(&grid), k, s, p)
                    .unwrap();
            let og = crate::nn::kmap::rows3(&og).unwrap();
            let y = apply_kernel_with(&x, &w, None, &map, ExecPolicy::Pairs).unwrap();
            let yd = scatter_dense(&x, &grid, d).conv3d(
                &kernel_to_dense(&w, k).unwrap(),
                None::<Tensor>,
                [s, s, s],
                [p, p, p],
                [1, 1, 1],
                1,
            );
            assert!(max_diff(&y, &gather_dense(&yd, &og)) < 1e-9, "strided k{k}");
            let y_im2col = apply_kernel_with(&x, &w, None, &map, ExecPolicy::Im2col).unwrap();
            assert!(max_diff(&y_im2col, &gather_dense(&yd, &og)) < 1e-9, "strided k{k} im2col");
            // Outside the active output set the dense result is exactly zero.
            let dn = yd.size()[2];
            let active: std::collections::HashSet<[i64; 3]> = og.iter().copied().collect();
            let inactive: Vec<[i64; 3]> =
                crate::nn::kmap::cube(dn as usize).into_iter().filter(|c| !active.contains(c)).collect();
            assert_eq!(gather_dense(&yd, &inactive).abs().max().double_value(&[]), 0.0);
            // Weight gradient of the strided conv.
            let probe = Tensor::randn([og.len() as i64, 2], (Kind::Double, Device::Cpu));
            let gw = Tensor::run_backward(&[(&y * &probe).sum(Kind::Double)], &[&w], false, false)[0].shallow_clone();
            let w2 = w.detach().set_requires_grad(true);
            let yd2 = scatter_dense(&x.detach(), &grid, d).conv3d(
                &kernel_to_dense(&w2, k).unwrap(),
                None::<Tensor>,
                [s, s, s],
                [p, p, p],
                [1, 1, 1],
                1,
            );
            let gw2 = Tensor::run_backward(&[(gather_dense(&yd2, &og) * &probe).sum(Kind::Double)], &[&w2], false, false)[0]
                .shallow_clone();
            assert!(max_diff(&gw, &gw2) < 1e-9, "strided k{k} weight grad");

            // Transposed: coarse → fine with the same pairs = conv_transpose3d at the fine sites.
            let t = map.transposed().unwrap();
            let wt = Tensor::randn([vol, 2, 3], (Kind::Double, Device::Cpu));
            let xc = Tensor::randn([og.len() as i64, 2], (Kind::Double, Device::Cpu));
            let yt = apply_kernel_with(&xc, &wt, None, &t, ExecPolicy::Pairs).unwrap();
            let yt2 = apply_kernel_with(&xc, &wt, None, &t, ExecPolicy::Im2col).unwrap();
            assert!(max_diff(&yt, &yt2) < 1e-9, "transposed k{k} im2col");
            // conv_transpose3d weight layout: [C_in, C_out, kx, ky, kz].
            let kk = k as i64;
            let wdt = wt.view([kk, kk, kk, 2, 3]).permute([3, 4, 0, 1, 2]);
            let dense_c = scatter_dense(&xc, &og, dn);
            let ytd = dense_c.conv_transpose3d(&wdt, None::<Tensor>, [s, s, s], [p, p, p], [0, 0, 0], 1, [1, 1, 1]);
            assert!(max_diff(&yt, &gather_dense(&ytd, &grid)) < 1e-9, "transposed k{k}");
        }
    }

    /// Per-axis kernels, strides and paddings (VoxelResBackBone8x's conv4 and conv_out) against a
    /// dense `conv3d`, inside the spatial shape: values at the produced sites, exact zeros elsewhere.
    #[test]
    fn per_axis_strided_equals_dense_conv3d() {
        tch::manual_seed(5);
        let mut rng = Rng::new(6);
        let d = 9i64;
        let grid: Vec<[i64; 3]> = crate::nn::kmap::cube(d as usize).into_iter().filter(|_| rng.uniform() < 0.2).collect();
        let n = grid.len() as i64;
        let x = Tensor::randn([n, 2], (Kind::Double, Device::Cpu));
        for (k, s, p) in [([3usize, 1, 1], [2i64, 1, 1], [0i64, 0, 0]), ([3, 3, 3], [2, 2, 2], [0, 1, 1])] {
            let vol = k.iter().product::<usize>() as i64;
            let w = Tensor::randn([vol, 2, 3], (Kind::Double, Device::Cpu));
            let (map, _, og) = KernelMap::strided_axes(
                &Tensor::zeros([n], (Kind::Int64, Device::Cpu)),
                &Tensor::from_slice2(&grid),
                k,
                s,
                p,
                Some([d; 3]),
            )
            .unwrap();
            let og = crate::nn::kmap::rows3(&og).unwrap();
            let y = apply_kernel_with(&x, &w, None, &map, ExecPolicy::Pairs).unwrap();
            let ki = k.map(|v| v as i64);
            let wd = w.view([ki[0], ki[1], ki[2], 2, 3]).permute([4, 3, 0, 1, 2]);
            let yd = scatter_dense(&x, &grid, d).conv3d(&wd, None::<Tensor>, s, p, [1, 1, 1], 1); // [1, 3, D0, D1, D2]
            let shp = yd.size();
            let at = |g: &[i64; 3]| ((g[0] * shp[3]) + g[1]) * shp[4] + g[2];
            let flat = yd.reshape([3, -1]).transpose(0, 1);
            let want = flat.index_select(0, &Tensor::from_slice(&og.iter().map(at).collect::<Vec<_>>()));
            assert!(max_diff(&y, &want) < 1e-9, "{k:?} {s:?} {p:?}");
            let produced: std::collections::HashSet<i64> = og.iter().map(at).collect();
            let rest: Vec<i64> = (0..shp[2] * shp[3] * shp[4]).filter(|i| !produced.contains(i)).collect();
            assert_eq!(flat.index_select(0, &Tensor::from_slice(&rest)).abs().max().double_value(&[]), 0.0, "{k:?}");
            assert_eq!(map.volume() as i64, vol);
        }
    }

    #[test]
    fn spconv_layout_round_trip() {
        let w = Tensor::randn([27, 4, 6], (Kind::Float, Device::Cpu));
        let s = kernel_to_spconv(&w, 3).unwrap();
        assert_eq!(s.size(), vec![6, 3, 3, 3, 4]);
        // Element check: kernel[κ=(1,2,0)][ci=3][co=5] = spconv[5][1][2][0][3].
        let kappa = (3 + 2) * 3; // (1·3 + 2)·3 + 0
        assert_eq!(w.double_value(&[kappa, 3, 5]), s.double_value(&[5, 1, 2, 0, 3]));
        assert!(kernel_from_spconv(&s).unwrap().equal(&w));
        assert!(kernel_from_spconv(&Tensor::zeros([2, 3], (Kind::Float, Device::Cpu))).is_err());
    }
}
