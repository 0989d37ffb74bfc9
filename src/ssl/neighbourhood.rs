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
    // Dilation: cell → min Chebyshev ring.
    let mut dil: FxHashMap<[i32; 3], u8> =
        map_with_capacity(kept_instances.iter().map(|&j| instances[j].len()).sum::<usize>() * 8);
    let mut order: Vec<[i32; 3]> = Vec::new();
    for &j in &kept_instances {
        for &v in &instances[j] {
            let c = v_o[v];
            for dx in -r..=r {
                for dy in -r..=r {
                    for dz in -r..=r {
                        let ring = dx.abs().max(dy.abs()).max(dz.abs()) as u8;
                        let q = [c[0] + dx, c[1] + dy, c[2] + dz];
                        match dil.get_mut(&q) {
                            Some(e) => *e = (*e).min(ring),
                            None => {
                                dil.insert(q, ring);
                                order.push(q);
                            }
                        }
                    }
                }
            }
        }
    }
    let dilated = order.len();
    // Deterministic order: sort cells (the hash map order is not part of the result).
    order.sort_unstable();
    let mut occupied = Vec::new();
    let mut cand = Vec::new();
    for q in &order {
        if occ_index.contains_key(q) {
            occupied.push(*q);
        } else {
            cand.push(*q);
        }
    }
    let n_unobs = (cfg.unobs_ratio * cand.len() as f64).floor() as usize;
    let keys: Vec<u64> = (0..cand.len()).map(|_| rng.next_u64()).collect();
    let mut ci: Vec<usize> = (0..cand.len()).collect();
    match cfg.sampling {
        UnobsSampling::RingPriority => {
            // One hash lookup per candidate, not one per comparison.
            let ring: Vec<u8> = cand.iter().map(|c| dil[c]).collect();
            ci.sort_unstable_by_key(|&i| (ring[i], keys[i]));
        }
        UnobsSampling::Uniform => ci.sort_unstable_by_key(|&i| keys[i]),
    }
    let mut cells: Vec<[i32; 3]> = occupied;
    cells.extend(ci[..n_unobs].iter().map(|&i| cand[i]));
    if cells.len() > cfg.max_q {
        // Uniform subsample of the whole set keeps the proportions of the three parts.
        let mut p = rng.permutation(cells.len());
        p.truncate(cfg.max_q);
        p.sort_unstable();
        cells = p.into_iter().map(|i| cells[i]).collect();
    }
    let mut out = Neighbourhood { kept_instances, dilated, ..Default::default() };
    for c in cells {
        let (kind, occ) = match occ_index.get(&c) {
            Some(&i) if visible[i as usize] => (QKind::Vis, i),
            Some(&i) => (QKind::Mask, i),
            None => (QKind::Unobs, u32::MAX),
        };
        out.cells.push(c);
        out.kind.push(kind);
        out.occ.push(occ);
        out.ring.push(dil[&c]);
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
}
