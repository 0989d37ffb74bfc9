//! CenterPoint's voxelization (spec B1) as OpenPCDet runs it with spconv 2.x
//! (`spconv.utils.Point2VoxelCPU3d`, then `MeanVFE`): voxel `(z, y, x) = floor((p − range_min) /
//! voxel_size)` per axis in float32, points outside the range dropped, voxels numbered in order of
//! their first point, the first `max_points` points (input order) of each kept, new voxels beyond
//! `max_voxels` dropped; the voxel feature is the mean of its kept points.
use crate::error::{Error, Result};
use crate::geom::hash::FxHashMap;

/// Voxels of one scan.
#[derive(Debug, Clone, PartialEq)]
pub struct Voxels {
    /// `[M][C]` mean of the kept points' features (MeanVFE).
    pub features: Vec<Vec<f32>>,
    /// `[M]` `(z, y, x)` voxel indices, in order of first appearance.
    pub coords: Vec<[i32; 3]>,
    /// `[M]` points kept per voxel (≤ `max_points`).
    pub num_points: Vec<u32>,
}

/// The voxel grid: `grid = round((max − min) / voxel_size)` cells per axis (x, y, z).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelGrid {
    pub voxel_size: [f32; 3],
    /// `[x_min, y_min, z_min, x_max, y_max, z_max]`.
    pub range: [f32; 6],
}

impl VoxelGrid {
    /// Cells per axis `(x, y, z)`.
    pub fn grid_size(&self) -> [i64; 3] {
        [0, 1, 2].map(|a| ((self.range[a + 3] - self.range[a]) / self.voxel_size[a]).round() as i64)
    }

    /// OpenPCDet's `sparse_shape` `(D, H, W) = (z + 1, y, x)`: one extra z layer, as
    /// `VoxelResBackBone8x` builds its input tensor.
    pub fn sparse_shape(&self) -> [i64; 3] {
        let g = self.grid_size();
        [g[2] + 1, g[1], g[0]]
    }

    /// The `(z, y, x)` voxel of point `p`, None outside the range (or not finite).
    pub fn cell_of(&self, p: [f32; 3]) -> Option<[i32; 3]> {
        self.cell_at(self.grid_size(), p)
    }

    fn cell_at(&self, g: [i64; 3], p: [f32; 3]) -> Option<[i32; 3]> {
        let c = [0, 1, 2].map(|a| ((p[a] - self.range[a]) / self.voxel_size[a]).floor());
        if (0..3).any(|a| !(c[a] >= 0.0 && (c[a] as i64) < g[a])) {
            return None;
        }
        Some([c[2] as i32, c[1] as i32, c[0] as i32])
    }

    /// Voxelize `points` (`[x, y, z, features…]`, `channels` values a point, row-major).
    pub fn voxelize(&self, points: &[f32], channels: usize, max_points: usize, max_voxels: usize) -> Result<Voxels> {
        if channels < 3 || !points.len().is_multiple_of(channels) {
            return Err(Error::data("points", format!("{} values are not rows of {channels} ≥ 3 channels", points.len())));
        }
        if max_points == 0 {
            return Err(Error::config("max_points_per_voxel", "must be ≥ 1"));
        }
        let g = self.grid_size();
        let mut slot: FxHashMap<[i32; 3], usize> = FxHashMap::default();
        let (mut sums, mut coords, mut num) = (Vec::<Vec<f32>>::new(), Vec::new(), Vec::<u32>::new());
        for p in points.chunks_exact(channels) {
            let Some(zyx) = self.cell_at(g, [p[0], p[1], p[2]]) else { continue }; // outside the range (or not finite)
            let v = match slot.get(&zyx) {
                Some(&v) => v,
                None if coords.len() >= max_voxels => continue,
                None => {
                    slot.insert(zyx, coords.len());
                    coords.push(zyx);
                    sums.push(vec![0.0; channels]);
                    num.push(0);
                    coords.len() - 1
                }
            };
            if (num[v] as usize) < max_points {
                for (s, &x) in sums[v].iter_mut().zip(p) {
                    *s += x;
                }
                num[v] += 1;
            }
        }
        let features = sums.into_iter().zip(&num).map(|(s, &n)| s.into_iter().map(|x| x / n.max(1) as f32).collect()).collect();
        Ok(Voxels { features, coords, num_points: num })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Worked by hand: 0.5 m voxels over [0, 2)³; two points share voxel (z0, y0, x1), a third lands in
    /// (z1, y1, x0), one is outside; max 1 point keeps only the first of the shared voxel.
    #[test]
    fn first_appearance_order_cap_and_mean() {
        let g = VoxelGrid { voxel_size: [0.5; 3], range: [0.0, 0.0, 0.0, 2.0, 2.0, 2.0] };
        assert_eq!(g.grid_size(), [4, 4, 4]);
        assert_eq!(g.sparse_shape(), [5, 4, 4]);
        let pts = [0.6f32, 0.1, 0.2, 10.0, 0.2, 0.7, 0.9, 20.0, 0.7, 0.1, 0.4, 30.0, 2.5, 0.0, 0.0, 1.0];
        let v = g.voxelize(&pts, 4, 10, 100).unwrap();
        assert_eq!(v.coords, vec![[0, 0, 1], [1, 1, 0]]);
        assert_eq!(v.num_points, vec![2, 1]);
        assert_eq!(v.features[0], vec![0.65, 0.1, 0.3, 20.0]);
        let v1 = g.voxelize(&pts, 4, 1, 100).unwrap();
        assert_eq!(v1.features[0], vec![0.6, 0.1, 0.2, 10.0]);
        let capped = g.voxelize(&pts, 4, 10, 1).unwrap();
        assert_eq!((capped.coords.len(), capped.num_points[0]), (1, 2), "a full voxel table still takes points into its voxels");
        assert!(g.voxelize(&pts[..5], 4, 10, 100).is_err());
    }
}
