//! Grid levels of PTv3: the sparse structure of each stage (coordinates, serialization, cached kernel
//! maps and patch groupings) and the serialized pooling that links consecutive levels (§A7). The
//! geometry depends only on coordinates, so the whole hierarchy is built before any feature flows.
use crate::error::{Error, Result};
use crate::nn::attention::PatchGrouping;
use crate::nn::kmap::{KernelMap, KmapBackend};
use crate::nn::ptv3::batch::PointBatch;
use crate::nn::segment::{Clusters, Reduce};
use crate::nn::serialize::{Curve, Serialization};
use crate::nn::voxel::MAX_LOCAL_COORD;
use crate::util::rng::Rng;
use std::cell::RefCell;
use std::rc::Rc;
use tch::{Device, Kind, Tensor};

/// One grid level (stage `s`, cell = input cell · 2^s).
#[derive(Debug)]
pub struct SparseLevel {
    pub stage: usize,
    /// `[N_s, 3]` int64 local grid coordinates (caller's frame minus `origin >> s`).
    pub grid: Tensor,
    /// `[N_s]` int64 sample index.
    pub batch: Tensor,
    /// `[N_s, 3]` float32 mean coordinate of the input points in each cell.
    pub coord: Tensor,
    /// Cells per sample (rows are grouped by sample, in sample order).
    pub counts: Vec<i64>,
    /// Per-sample random keys (from [`PointBatch::keys`]): drop-path masks drawn per sample.
    pub keys: Option<Rc<[u64]>>,
    pub ser: Serialization,
    backend: KmapBackend,
    kmaps: RefCell<Vec<(usize, Rc<KernelMap>)>>,
    patches: RefCell<Vec<(i64, Rc<PatchGrouping>)>>,
}

impl SparseLevel {
    pub fn len(&self) -> i64 {
        self.grid.size()[0]
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Submanifold kernel map of size `k`, built on first use and shared by all blocks of the level.
    pub fn kmap(&self, k: usize) -> Result<Rc<KernelMap>> {
        if let Some((_, m)) = self.kmaps.borrow().iter().find(|(kk, _)| *kk == k) {
            return Ok(m.clone());
        }
        let _span = tracing::trace_span!("kmap", stage = self.stage, k).entered();
        let t = crate::nn::ptv3::timing::start();
        let m = Rc::new(KernelMap::submanifold(&self.batch, &self.grid, k, self.backend)?);
        crate::nn::ptv3::timing::stop(crate::nn::ptv3::timing::Part::KernelMap, t);
        self.kmaps.borrow_mut().push((k, m.clone()));
        Ok(m)
    }

    /// Patch grouping for patch size `k` (cached).
    pub fn patches(&self, k: i64) -> Result<Rc<PatchGrouping>> {
        if let Some((_, g)) = self.patches.borrow().iter().find(|(kk, _)| *kk == k) {
            return Ok(g.clone());
        }
        let g = Rc::new(PatchGrouping::new(&self.counts, k, self.grid.device())?);
        self.patches.borrow_mut().push((k, g.clone()));
        Ok(g)
    }

    /// Serialized pooling geometry (stride 2): `code >> 3`, clusters by row 0, parent cells
    /// `grid[head] >> 1`, mean coordinates, re-sorted and (optionally) re-shuffled orders.
    pub fn pool(&self, perm: Option<Vec<usize>>) -> Result<(SparseLevel, Clusters)> {
        let shift = if self.ser.depth >= 1 { 3 } else { 0 };
        let code = self.ser.code.f_bitwise_right_shift_tensor_scalar(shift)?; // [R, N]
        let clusters = Clusters::from_keys(&code.f_get(0)?)?;
        let grid = self.grid.f_index_select(0, &clusters.head)?.f_bitwise_right_shift_tensor_scalar(1)?;
        let batch = self.batch.f_index_select(0, &clusters.head)?;
        let coord = clusters.reduce(&self.coord, Reduce::Mean)?;
        let ser = Serialization::from_codes(
            code.f_index_select(1, &clusters.head)?,
            self.ser.depth.saturating_sub(1),
            self.ser.curves.clone(),
        )?;
        let ser = match perm {
            Some(p) => ser.permuted(&p)?,
            None => ser,
        };
        let b = self.counts.len() as i64;
        let counts: Vec<i64> = Vec::try_from(&batch.f_bincount(None::<Tensor>, b)?.f_to_device(Device::Cpu)?)?;
        let level = SparseLevel {
            stage: self.stage + 1,
            grid,
            batch,
            coord,
            counts,
            keys: self.keys.clone(),
            ser,
            backend: self.backend,
            kmaps: RefCell::new(Vec::new()),
            patches: RefCell::new(Vec::new()),
        };
        Ok((level, clusters))
    }
}

/// Where PTv3 permutes its curve rows (Pointcept's `shuffle_orders`): at the input serialization
/// and after every pooling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShufflePlan {
    pub input: bool,
    pub pooled: bool,
}

impl ShufflePlan {
    pub const NEVER: ShufflePlan = ShufflePlan { input: false, pooled: false };
    pub const ALWAYS: ShufflePlan = ShufflePlan { input: true, pooled: true };
}

/// Row permutations to apply instead of random draws, to replay a forward of another
/// implementation exactly (Pointcept draws them with `torch.randperm`): `input` at level 0 (when the
/// plan shuffles it), `pooled[s − 1]` after the pooling into level `s` (when the plan shuffles
/// pooled levels). New row `j` is old row `perm[j]`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GivenPerms {
    pub input: Option<Vec<usize>>,
    pub pooled: Vec<Vec<usize>>,
}

/// All levels of one forward pass and the poolings between them.
#[derive(Debug)]
pub struct Hierarchy {
    pub levels: Vec<SparseLevel>,
    /// `pools[s]` groups level `s` into level `s + 1`.
    pub pools: Vec<Clusters>,
    /// Each sample's origin subtracted from the caller's grid: its minimum rounded down to a multiple
    /// of `2^(S−1)` on every axis (per sample, so that a sample's levels, codes and patches do not
    /// depend on the samples it is batched with).
    pub origins: Vec<[i64; 3]>,
}

impl Hierarchy {
    /// Build `stages` levels for `batch`. Where `shuffle` says so, the curve rows are permuted by
    /// `rng` (at level 0 and after every pooling), or by `given` when it is passed.
    pub fn build(
        batch: &PointBatch,
        stages: usize,
        curves: &[Curve],
        shuffle: ShufflePlan,
        backend: KmapBackend,
        rng: &mut Rng,
        given: Option<&GivenPerms>,
    ) -> Result<Self> {
        if batch.is_empty() {
            return Err(Error::data("point batch", "no points"));
        }
        let origins = sample_origins(batch, stages)?;
        let local: Vec<[i64; 3]> = batch
            .grid_host
            .iter()
            .zip(&batch.batch_host)
            .map(|(g, &b)| {
                let o = origins[b as usize];
                [g[0] - o[0], g[1] - o[1], g[2] - o[2]]
            })
            .collect();
        let device = batch.device();
        let ser = match (shuffle.input, given) {
            (true, Some(g)) => {
                let perm = g.input.as_ref().ok_or_else(|| Error::runtime("given permutations lack the input one"))?;
                Serialization::encode(&local, &batch.batch_host, batch.num_samples(), curves, None, device)?.permuted(perm)?
            }
            (input, _) => {
                Serialization::encode(&local, &batch.batch_host, batch.num_samples(), curves, input.then_some(&mut *rng), device)?
            }
        };
        let flat: Vec<i64> = local.iter().flatten().copied().collect();
        let level0 = SparseLevel {
            stage: 0,
            grid: Tensor::f_from_slice(&flat)?.f_view([-1, 3])?.f_to_device(device)?,
            batch: batch.batch.shallow_clone(),
            coord: batch.coord.f_to_kind(Kind::Float)?,
            counts: batch.counts(),
            keys: batch.keys.clone(),
            ser,
            backend,
            kmaps: RefCell::new(Vec::new()),
            patches: RefCell::new(Vec::new()),
        };
        let mut levels = vec![level0];
        let mut pools = Vec::new();
        for s in 1..stages {
            let perm = match (shuffle.pooled, given) {
                (false, _) => None,
                (true, Some(g)) => Some(g.pooled.get(s - 1).cloned().ok_or_else(|| {
                    Error::runtime(format!("given permutations lack the one after pooling {s} ({} given)", g.pooled.len()))
                })?),
                (true, None) => Some(rng.permutation(curves.len())),
            };
            let (next, clusters) = levels.last().expect("level 0 exists").pool(perm)?;
            levels.push(next);
            pools.push(clusters);
        }
        Ok(Hierarchy { levels, pools, origins })
    }

    /// Grid coordinates of level `s` in the caller's frame: `floor(grid / 2^s)`.
    pub fn caller_grid(&self, s: usize) -> Result<Tensor> {
        let o: Vec<i64> = self.origins.iter().flat_map(|o| o.map(|v| v >> s)).collect();
        let lv = &self.levels[s];
        let per_row = Tensor::f_from_slice(&o)?.f_view([-1, 3])?.f_to_device(lv.grid.device())?.f_index_select(0, &lv.batch)?;
        Ok(lv.grid.f_add(&per_row)?)
    }

    /// Map from level-0 rows to level-`s` rows (composition of the pooling inverses).
    pub fn inverse_to(&self, s: usize) -> Result<Tensor> {
        let n0 = self.levels[0].len();
        let mut m = Tensor::f_arange(n0, (Kind::Int64, self.levels[0].grid.device()))?;
        for p in &self.pools[..s] {
            m = p.inverse.f_index_select(0, &m)?;
        }
        Ok(m)
    }
}

/// Each sample's origin (its minimum on every axis, rounded down to a multiple of `2^(stages−1)`),
/// with the extent check: local coordinates must fit the kernel-map keys.
fn sample_origins(batch: &PointBatch, stages: usize) -> Result<Vec<[i64; 3]>> {
    let align = 1i64 << (stages.max(1) - 1);
    let b = batch.num_samples();
    let (mut origin, mut max) = (vec![[i64::MAX; 3]; b], vec![[i64::MIN; 3]; b]);
    for (g, &s) in batch.grid_host.iter().zip(&batch.batch_host) {
        let s = s as usize;
        for a in 0..3 {
            origin[s][a] = origin[s][a].min(g[a]);
            max[s][a] = max[s][a].max(g[a]);
        }
    }
    for s in 0..b {
        for a in 0..3 {
            origin[s][a] = origin[s][a].div_euclid(align) * align;
            if max[s][a] - origin[s][a] > MAX_LOCAL_COORD {
                return Err(Error::data(
                    "point batch",
                    format!("sample {s}: grid axis {a} spans {}..={} (more than {MAX_LOCAL_COORD} cells)", origin[s][a], max[s][a]),
                ));
            }
        }
    }
    Ok(origin)
}
