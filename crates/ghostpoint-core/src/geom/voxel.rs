//! Voxel grids: integer coordinates, 64-bit keys with the batch index in the high bits, and Pointcept's
//! `GridSample` (one point per occupied voxel) in train mode (random representative) and test mode
//! (first point).
use crate::error::{Error, Result};
use crate::util::rng::Rng;

/// Largest accepted |coordinate| of a point on any axis, metres. Readers and the loader drop points
/// beyond it (and non-finite ones) with a counted warning; at a 0.01 m grid a cloud spanning
/// ±`MAX_COORD_M` still fits the 2^21 cells a packed key holds per axis.
pub const MAX_COORD_M: f32 = 4096.0;

/// Whether a point's x, y, z are finite and within ±[`MAX_COORD_M`].
#[inline]
pub fn plausible(p: [f32; 3]) -> bool {
    p.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORD_M)
}

/// Bits per axis in a packed voxel key; coordinates must lie in [0, 2^21).
pub const AXIS_BITS: u32 = 21;
pub const AXIS_MAX: i64 = (1 << AXIS_BITS) - 1;

/// Pack an unbatched (x, y, z), each in [0, 2^21), into 63 bits. See [`key_b`] for batched keys.
#[inline]
pub fn key(x: i64, y: i64, z: i64) -> u64 {
    ((x as u64) << (2 * AXIS_BITS)) | ((y as u64) << AXIS_BITS) | (z as u64)
}

/// Batched key: 16 bits of batch above 16-bit-per-axis coordinates (PTv3 levels need ≤ 2^16 cells an
/// axis: 3.2 km at 0.05 m). Used by the sparse operators.
#[inline]
pub fn key_b(b: u32, x: i32, y: i32, z: i32) -> u64 {
    ((b as u64) << 48) | (((x as u64) & 0xFFFF) << 32) | (((y as u64) & 0xFFFF) << 16) | ((z as u64) & 0xFFFF)
}

#[inline]
pub fn unkey_b(k: u64) -> (u32, i32, i32, i32) {
    ((k >> 48) as u32, ((k >> 32) & 0xFFFF) as i32, ((k >> 16) & 0xFFFF) as i32, (k & 0xFFFF) as i32)
}

/// Result of grid sampling one cloud.
#[derive(Debug, Clone, Default)]
pub struct GridSample {
    /// Indices of the kept points (one per occupied voxel), in order of first occurrence.
    pub kept: Vec<usize>,
    /// Integer grid coordinate of each kept point, shifted so the minimum is 0 (Pointcept's GridSample).
    pub grid_coord: Vec<[i32; 3]>,
    /// For every input point, the index (into `kept`) of its voxel.
    pub inverse: Vec<u32>,
    /// Minimum integer coordinate subtracted (so that `floor(p / size) = grid_coord + origin`).
    pub origin: [i64; 3],
}

/// Pointcept's GridSample: `g = floor(p / size) − min(g)`; one point per voxel. Points are sorted by
/// voxel key (as Pointcept does; a sort beats a hash map here by ~2x), so voxels come out in key order.
/// With `rng`, the kept point is uniform among the voxel's points (deterministic for a seed); without,
/// the first point (lowest index) of each voxel is kept.
///
/// Errors (instead of overflowing or merging far-apart points into one voxel) when a coordinate is
/// not [`plausible`], the cell size is not positive and finite, or the cloud spans more than 2^21 cells
/// on an axis.
pub fn grid_sample(xyz: impl ExactSizeIterator<Item = [f32; 3]>, size: f32, mut rng: Option<&mut Rng>) -> Result<GridSample> {
    let n = xyz.len();
    if !(size.is_finite() && size > 0.0) {
        return Err(Error::runtime(format!("grid sampling: cell size {size} must be positive and finite")));
    }
    if n > u32::MAX as usize {
        return Err(Error::runtime(format!("grid sampling: {n} points exceed the 2^32 a cloud may hold")));
    }
    let inv = 1.0 / size;
    let mut cells: Vec<[i64; 3]> = Vec::with_capacity(n);
    for (i, p) in xyz.enumerate() {
        if !plausible(p) {
            return Err(Error::runtime(format!(
                "grid sampling: point {i} at ({}, {}, {}) is non-finite or beyond ±{MAX_COORD_M} m",
                p[0], p[1], p[2]
            )));
        }
        cells.push([(p[0] * inv).floor() as i64, (p[1] * inv).floor() as i64, (p[2] * inv).floor() as i64]);
    }
    if n == 0 {
        return Ok(GridSample::default());
    }
    let mut origin = [i64::MAX; 3];
    let mut top = [i64::MIN; 3];
    for c in &cells {
        for a in 0..3 {
            origin[a] = origin[a].min(c[a]);
            top[a] = top[a].max(c[a]);
        }
    }
    for a in 0..3 {
        if top[a] - origin[a] > AXIS_MAX {
            return Err(Error::runtime(format!(
                "grid sampling: the cloud spans {} cells of {size} m on axis {a}, more than the {} a voxel key holds",
                top[a] - origin[a] + 1,
                AXIS_MAX + 1
            )));
        }
    }
    let mut pairs: Vec<(u64, u32)> =
        cells.iter().enumerate().map(|(i, c)| (key(c[0] - origin[0], c[1] - origin[1], c[2] - origin[2]), i as u32)).collect();
    pairs.sort_unstable();
    let mut kept = Vec::new();
    let mut grid_coord = Vec::new();
    let mut inverse = vec![0u32; n];
    let mut s = 0;
    while s < n {
        let k = pairs[s].0;
        let mut e = s + 1;
        while e < n && pairs[e].0 == k {
            e += 1;
        }
        let v = kept.len() as u32;
        let pick = match rng.as_deref_mut() {
            Some(r) => s + r.below((e - s) as u64) as usize,
            None => s,
        };
        kept.push(pairs[pick].1 as usize);
        let m = (1u64 << AXIS_BITS) - 1;
        grid_coord.push([(k >> (2 * AXIS_BITS)) as i32, ((k >> AXIS_BITS) & m) as i32, (k & m) as i32]);
        for p in &pairs[s..e] {
            inverse[p.1 as usize] = v;
        }
        s = e;
    }
    Ok(GridSample { kept, grid_coord, inverse, origin })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_point_per_voxel_and_inverse() {
        let pts = vec![[0.01f32, 0.01, 0.01], [0.02, 0.03, 0.04], [0.06, 0.0, 0.0], [-0.01, 0.0, 0.0]];
        let g = grid_sample(pts.iter().copied(), 0.05, None).unwrap();
        // Voxels in key order: [0,0,0] (point 3), [1,0,0] (points 0, 1), [2,0,0] (point 2).
        assert_eq!(g.kept, vec![3, 0, 2]);
        assert_eq!(g.origin, [-1, 0, 0]);
        assert_eq!(g.grid_coord, vec![[0, 0, 0], [1, 0, 0], [2, 0, 0]]);
        assert_eq!(g.inverse, vec![1, 1, 2, 0]);
        let mut rng = Rng::new(1);
        let mut seen = [0usize; 2];
        for _ in 0..2000 {
            let g = grid_sample(pts.iter().copied(), 0.05, Some(&mut rng)).unwrap();
            seen[g.kept[1]] += 1;
        }
        assert!(seen[0] > 800 && seen[1] > 800, "{seen:?}");
        assert_eq!(unkey_b(key_b(7, 1, 65535, 3)), (7, 1, 65535, 3));
    }

    #[test]
    fn hostile_coordinates_are_errors_not_overflows() {
        // Before: +inf / -inf saturated to i64::MAX / MIN and `c - origin` overflowed (a panic).
        for bad in [f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1e30, 4096.5] {
            let pts = [[0.0f32, 0.0, 0.0], [bad, 0.0, 0.0]];
            let e = grid_sample(pts.iter().copied(), 0.05, None).unwrap_err().to_string();
            assert!(e.contains("point 1") && e.contains("4096"), "{e}");
        }
        // Within range on both ends: 8192 m / 0.05 m = 163,840 cells, which fits.
        let g = grid_sample([[-4096.0f32, 0.0, 0.0], [4096.0, 0.0, 0.0]].into_iter(), 0.05, None).unwrap();
        assert_eq!(g.grid_coord, vec![[0, 0, 0], [163_840, 0, 0]]);
        // A grid so fine the span exceeds 2^21 cells: 8192 m / 0.001 m = 8.2 M cells.
        let e = grid_sample([[-4096.0f32, 0.0, 0.0], [4096.0, 0.0, 0.0]].into_iter(), 0.001, None).unwrap_err();
        assert!(e.to_string().contains("axis 0"), "{e}");
        assert!(grid_sample([[0.0f32; 3]].into_iter(), 0.0, None).is_err());
        assert!(plausible([4096.0, -4096.0, 0.0]) && !plausible([0.0, f32::NAN, 0.0]));
    }
}
