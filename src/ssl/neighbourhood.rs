//! GhostPoint's neighbourhood sampling (paper §3.2 "New Voxels Sampling"): keep the pseudo-instances
//! with at least one student-visible voxel (visibility filter), dilate their occupancy with a
//! ks × ks × ks kernel in a hash set (instance voxel dilation), keep every occupied voxel of the
//! dilation and a fixed fraction of the never-occupied ones (ring priority: nearest rings to the
//! instance first, random inside a ring — the appendix's "low ratios concentrate samples near the
//! instance boundaries"), cap |Q|, and split Q into Q_vis / Q_mask / Q_unobs.
//!
//! All coordinates are integer cells of the loss level (0.2 m) of one scene.
use crate::geom::hash::{map_with_capacity, FxHashMap};
use crate::util::rng::Rng;
use serde::{Deserialize, Serialize};

/// How never-occupied candidates are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnobsSampling {
    /// Nearest Chebyshev rings first, uniform inside a ring [assumed default].
    RingPriority,
    /// Uniform over all candidates.
    Uniform,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct NeighbourhoodConfig {
    /// Dilation kernel size `ks` (odd; paper default 5 → ±2 cells = ±0.4 m).
    pub ks: usize,
    /// Subsample ratio of the unobserved candidates (paper default 0.5).
    pub unobs_ratio: f64,
    /// Cap on |Q| per view [assumed 32768].
    pub max_q: usize,
    pub sampling: UnobsSampling,
}

impl Default for NeighbourhoodConfig {
    fn default() -> Self {
        NeighbourhoodConfig { ks: 5, unobs_ratio: 0.5, max_q: 32_768, sampling: UnobsSampling::RingPriority }
    }
}

/// Which part of Q a voxel belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum QKind {
    /// Occupied and visible to the student (Q ∩ V^vis).
    Vis,
    /// Occupied but masked for the student (Q ∩ V^mask).
    Mask,
    /// Never occupied (Q \ V^o).
    Unobs,
}

#[derive(Debug, Clone, Default)]
pub struct Neighbourhood {
    /// Cells of Q.
    pub cells: Vec<[i32; 3]>,
    pub kind: Vec<QKind>,
    /// Index into V^o for occupied voxels (Vis/Mask), `u32::MAX` for Unobs.
    pub occ: Vec<u32>,
    /// Chebyshev distance to the nearest kept instance voxel (0 for instance voxels).
    pub ring: Vec<u8>,
    /// Instances kept by the visibility filter (indices into the input list).
    pub kept_instances: Vec<usize>,
    /// Dilated candidates before sampling (|Q^dil|).
    pub dilated: usize,
}

impl Neighbourhood {
    pub fn count(&self, k: QKind) -> usize {
        self.kind.iter().filter(|&&x| x == k).count()
    }
}

/// Largest bounding volume (cells) dilated on a dense ring grid; larger scenes use a hash map.
const DENSE_MAX_CELLS: usize = 1 << 25;

/// The ks-dilation of `seeds` (cells) as `(cell, ring)` sorted by cell, `ring` the Chebyshev
/// distance to the nearest seed (≤ r). Dense: a u8 grid over the seeds' bounding box, written with
/// contiguous z runs and read in index order (which is the cells' lexicographic order, so no sort);
/// the hash path is the reference and the fallback for very large boxes.
pub fn dilate(seeds: &[[i32; 3]], r: i32) -> Vec<([i32; 3], u8)> {
    if seeds.is_empty() {
        return Vec::new();
    }
    let (mut lo, mut hi) = ([i32::MAX; 3], [i32::MIN; 3]);
    for c in seeds {
        for a in 0..3 {
            lo[a] = lo[a].min(c[a] - r);
            hi[a] = hi[a].max(c[a] + r);
        }
    }
    let dims = [(hi[0] - lo[0] + 1) as usize, (hi[1] - lo[1] + 1) as usize, (hi[2] - lo[2] + 1) as usize];
    match dims[0].checked_mul(dims[1]).and_then(|v| v.checked_mul(dims[2])) {
        Some(vol) if vol <= DENSE_MAX_CELLS => dilate_dense(seeds, r, lo, dims),
        _ => dilate_hash(seeds, r),
    }
}

fn dilate_dense(seeds: &[[i32; 3]], r: i32, lo: [i32; 3], dims: [usize; 3]) -> Vec<([i32; 3], u8)> {
    let (ny, nz) = (dims[1], dims[2]);
    let mut ring = vec![u8::MAX; dims[0] * ny * nz];
    // Ring of each z offset inside a (dx, dy) column: max(|dx|, |dy|, |dz|).
    for c in seeds {
        let base = [(c[0] - lo[0]) as usize, (c[1] - lo[1]) as usize, (c[2] - lo[2]) as usize];
        for dx in -r..=r {
            for dy in -r..=r {
                let col = dx.abs().max(dy.abs());
                let row = ((base[0] as i32 + dx) as usize * ny + (base[1] as i32 + dy) as usize) * nz;
                let z0 = base[2] - r as usize;
                for (k, e) in ring[row + z0..row + z0 + (2 * r as usize + 1)].iter_mut().enumerate() {
                    let v = col.max((k as i32 - r).abs()) as u8;
                    if v < *e {
                        *e = v;
                    }
                }
            }
        }
    }
    let mut out = Vec::new();
    for (i, &v) in ring.iter().enumerate() {
        if v != u8::MAX {
            let (x, rest) = (i / (ny * nz), i % (ny * nz));
            out.push(([lo[0] + x as i32, lo[1] + (rest / nz) as i32, lo[2] + (rest % nz) as i32], v));
        }
    }
    out
}

/// Hash-map dilation (the reference for [`dilate`]).
pub fn dilate_hash(seeds: &[[i32; 3]], r: i32) -> Vec<([i32; 3], u8)> {
    let mut dil: FxHashMap<[i32; 3], u8> = map_with_capacity(seeds.len() * 8);
    for c in seeds {
        for dx in -r..=r {
            for dy in -r..=r {
                for dz in -r..=r {
                    let ring = dx.abs().max(dy.abs()).max(dz.abs()) as u8;
                    let e = dil.entry([c[0] + dx, c[1] + dy, c[2] + dz]).or_insert(ring);
                    *e = (*e).min(ring);
                }
            }
        }
    }
    let mut out: Vec<([i32; 3], u8)> = dil.into_iter().collect();
    out.sort_unstable();
    out
}

/// `v_o`: cells of the teacher's occupied voxels V^o; `visible[i]`: voxel i is in V^vis;
/// `instances`: pseudo-instances as lists of V^o indices.
pub fn sample_neighbourhood(
    v_o: &[[i32; 3]],
    visible: &[bool],
    instances: &[Vec<usize>],
    cfg: &NeighbourhoodConfig,
    rng: &mut Rng,
) -> Neighbourhood {
    let kept_instances: Vec<usize> = (0..instances.len()).filter(|&j| instances[j].iter().any(|&v| visible[v])).collect();
    let occ_index: FxHashMap<[i32; 3], u32> = v_o.iter().enumerate().map(|(i, c)| (*c, i as u32)).collect();
    let r = (cfg.ks / 2) as i32;
    // Dilation: (cell, min Chebyshev ring), in cell order (the hash map order is not part of the result).
    let seeds: Vec<[i32; 3]> = kept_instances.iter().flat_map(|&j| instances[j].iter().map(|&v| v_o[v])).collect();
    let dil = dilate(&seeds, r);
    let dilated = dil.len();
    // (cell, ring, V^o index) of the occupied cells, then the never-occupied candidates.
    let mut occupied: Vec<([i32; 3], u8, u32)> = Vec::new();
    let mut cand: Vec<([i32; 3], u8)> = Vec::new();
    for &(q, ring) in &dil {
        match occ_index.get(&q) {
            Some(&i) => occupied.push((q, ring, i)),
            None => cand.push((q, ring)),
        }
    }
    let n_unobs = (cfg.unobs_ratio * cand.len() as f64).floor() as usize;
    let keys: Vec<u64> = (0..cand.len()).map(|_| rng.next_u64()).collect();
    let mut ci: Vec<usize> = (0..cand.len()).collect();
    // Only the first n_unobs of the (ring, key) order are kept: select them, then sort that prefix
    // (the same prefix, in the same order, as sorting everything; keys are distinct 64-bit draws).
    let mut order_prefix = |key: &dyn Fn(usize) -> (u8, u64)| {
        if n_unobs > 0 && n_unobs < ci.len() {
            ci.select_nth_unstable_by_key(n_unobs - 1, |&i| key(i));
        }
        ci.truncate(n_unobs);
        ci.sort_unstable_by_key(|&i| key(i));
    };
    match cfg.sampling {
        UnobsSampling::RingPriority => order_prefix(&|i| (cand[i].1, keys[i])),
        UnobsSampling::Uniform => order_prefix(&|i| (0, keys[i])),
    }
    let mut cells: Vec<([i32; 3], u8, u32)> = occupied;
    cells.extend(ci.iter().map(|&i| (cand[i].0, cand[i].1, u32::MAX)));
    if cells.len() > cfg.max_q {
        // Uniform subsample of the whole set keeps the proportions of the three parts.
        let mut p = rng.permutation(cells.len());
        p.truncate(cfg.max_q);
        p.sort_unstable();
        cells = p.into_iter().map(|i| cells[i]).collect();
    }
    let mut out = Neighbourhood { kept_instances, dilated, ..Default::default() };
    for (c, ring, i) in cells {
        let kind = match i {
            u32::MAX => QKind::Unobs,
            i if visible[i as usize] => QKind::Vis,
            _ => QKind::Mask,
        };
        out.cells.push(c);
        out.kind.push(kind);
        out.occ.push(i);
        out.ring.push(ring);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_voxel_dilates_to_125_and_parts_are_right() {
        let v_o = vec![[10, 10, 10], [11, 10, 10], [30, 30, 30]];
        let cfg = NeighbourhoodConfig { unobs_ratio: 1.0, ..Default::default() };
        // Instance {0}: visible. Voxel 1 is occupied but masked and lies inside the dilation.
        let n = sample_neighbourhood(&v_o, &[true, false, true], &[vec![0]], &cfg, &mut Rng::new(0));
        assert_eq!(n.dilated, 125);
        assert_eq!(n.cells.len(), 125);
        assert_eq!(n.count(QKind::Vis), 1);
        assert_eq!(n.count(QKind::Mask), 1);
        assert_eq!(n.count(QKind::Unobs), 123);
        assert!(!n.cells.contains(&[30, 30, 30]));
        // A fully masked instance is dropped by the visibility filter.
        let n = sample_neighbourhood(&v_o, &[false, false, true], &[vec![0, 1], vec![2]], &cfg, &mut Rng::new(0));
        assert_eq!(n.kept_instances, vec![1]);
        assert_eq!(n.cells.len(), 125);
        assert!(n.kind.iter().all(|k| *k != QKind::Mask));
    }

    #[test]
    fn ratio_ring_priority_and_cap() {
        let v_o = vec![[0, 0, 0]];
        let cfg = NeighbourhoodConfig { unobs_ratio: 0.2, ..Default::default() };
        let n = sample_neighbourhood(&v_o, &[true], &[vec![0]], &cfg, &mut Rng::new(1));
        assert_eq!(n.count(QKind::Unobs), (0.2f64 * 124.0).floor() as usize);
        // 24 samples from 124 candidates with ring priority: all 26 ring-1 cells come first.
        assert!(n.ring.iter().all(|&r| r <= 1), "{:?}", n.ring);
        let cfg = NeighbourhoodConfig { unobs_ratio: 1.0, max_q: 50, ..Default::default() };
        let n = sample_neighbourhood(&v_o, &[true], &[vec![0]], &cfg, &mut Rng::new(1));
        assert_eq!(n.cells.len(), 50);
    }

    #[test]
    fn dense_dilation_equals_the_hash_reference() {
        let mut rng = Rng::new(5);
        for r in [1, 2, 3] {
            let seeds: Vec<[i32; 3]> = (0..300)
                .map(|_| [rng.below(60) as i32 - 30, rng.below(40) as i32 - 200, rng.below(12) as i32 - 3])
                .chain([[5, 5, 5], [5, 5, 5]])
                .collect();
            assert_eq!(dilate(&seeds, r), dilate_hash(&seeds, r), "r = {r}");
        }
        assert_eq!(dilate(&[[0, 0, 0]], 2).len(), 125);
    }
}
