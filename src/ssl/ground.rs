//! Ground removal (GhostPoint says "non-ground points" without a method; the spec's default): in
//! 2 m × 2 m BEV cells, a point is ground if its z is below the cell's 5th-percentile z + 0.25 m; a
//! loss voxel is ground if the majority of its points are.
use crate::geom::hash::{map_with_capacity, FxHashMap};

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GroundConfig {
    /// BEV cell edge (m).
    pub cell: f32,
    /// Percentile of z taken as the cell's ground height.
    pub percentile: f32,
    /// Height above it still counted as ground (m).
    pub margin: f32,
}

impl Default for GroundConfig {
    fn default() -> Self {
        GroundConfig { cell: 2.0, percentile: 0.05, margin: 0.25 }
    }
}

/// Ground flag per point.
pub fn ground_points(xyz: &[[f32; 3]], cfg: &GroundConfig) -> Vec<bool> {
    let key = |p: &[f32; 3]| (((p[0] / cfg.cell).floor() as i64) << 32) ^ ((p[1] / cfg.cell).floor() as i64 & 0xFFFF_FFFF);
    let mut cells: FxHashMap<i64, Vec<f32>> = map_with_capacity(xyz.len() / 16 + 1);
    for p in xyz {
        cells.entry(key(p)).or_default().push(p[2]);
    }
    let level: FxHashMap<i64, f32> = cells
        .into_iter()
        .map(|(k, mut z)| {
            let i = ((z.len() as f32 - 1.0) * cfg.percentile).round() as usize;
            let (_, v, _) = z.select_nth_unstable_by(i, f32::total_cmp);
            (k, *v)
        })
        .collect();
    xyz.iter().map(|p| p[2] < level[&key(p)] + cfg.margin).collect()
}

/// Ground flag per voxel by majority vote of its points (`voxel_of[i]` = voxel of point i).
pub fn ground_voxels(point_ground: &[bool], voxel_of: &[usize], n_voxels: usize) -> Vec<bool> {
    let mut votes = vec![(0u32, 0u32); n_voxels];
    for (&g, &v) in point_ground.iter().zip(voxel_of) {
        votes[v].1 += 1;
        if g {
            votes[v].0 += 1;
        }
    }
    votes.iter().map(|&(g, n)| n > 0 && 2 * g > n).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_ground_and_a_box_on_it() {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                pts.push([i as f32 * 0.25, j as f32 * 0.25, 0.02 * ((i + j) % 3) as f32]);
            }
        }
        let n_ground = pts.len();
        for k in 0..50 {
            pts.push([5.0 + 0.01 * k as f32, 5.0, 0.5 + 0.02 * k as f32]);
        }
        let g = ground_points(&pts, &GroundConfig::default());
        assert!(g[..n_ground].iter().all(|&x| x));
        assert!(g[n_ground..].iter().all(|&x| !x));
        assert_eq!(ground_voxels(&[true, true, false, false, false], &[0, 0, 0, 1, 1], 2), vec![true, false]);
    }
}
