//! Voxel grids: integer coordinates, 64-bit keys with the batch index in the high bits, and Pointcept's
//! `GridSample` (one point per occupied voxel) in train mode (random representative) and test mode
//! (first point).
use crate::geom::hash::{map_with_capacity, FxHashMap};
use crate::util::rng::Rng;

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

/// Pointcept's GridSample: `g = floor(p / size) − min(g)`; one point per voxel. With `rng`, the kept
/// point is uniform among the voxel's points (reservoir sampling in point order, deterministic for a
/// seed); without, the first point of each voxel is kept.
pub fn grid_sample(xyz: impl ExactSizeIterator<Item = [f32; 3]>, size: f32, mut rng: Option<&mut Rng>) -> GridSample {
    let n = xyz.len();
    let inv = 1.0 / size;
    let cells: Vec<[i64; 3]> =
        xyz.map(|p| [(p[0] * inv).floor() as i64, (p[1] * inv).floor() as i64, (p[2] * inv).floor() as i64]).collect();
    if n == 0 {
        return GridSample::default();
    }
    let mut origin = [i64::MAX; 3];
    for c in &cells {
        for a in 0..3 {
            origin[a] = origin[a].min(c[a]);
        }
    }
    let mut map: FxHashMap<u64, u32> = map_with_capacity(n / 2);
    let mut kept = Vec::new();
    let mut counts: Vec<u32> = Vec::new();
    let mut grid_coord = Vec::new();
    let mut inverse = Vec::with_capacity(n);
    for (i, c) in cells.iter().enumerate() {
        let g = [(c[0] - origin[0]).min(AXIS_MAX), (c[1] - origin[1]).min(AXIS_MAX), (c[2] - origin[2]).min(AXIS_MAX)];
        let k = key(g[0], g[1], g[2]);
        let next = kept.len() as u32;
        let v = *map.entry(k).or_insert(next);
        if v == next {
            kept.push(i);
            counts.push(1);
            grid_coord.push([g[0] as i32, g[1] as i32, g[2] as i32]);
        } else if let Some(r) = rng.as_deref_mut() {
            let c = &mut counts[v as usize];
            *c += 1;
            if r.below(*c as u64) == 0 {
                kept[v as usize] = i;
            }
        }
        inverse.push(v);
    }
    GridSample { kept, grid_coord, inverse, origin }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_point_per_voxel_and_inverse() {
        let pts = vec![[0.01f32, 0.01, 0.01], [0.02, 0.03, 0.04], [0.06, 0.0, 0.0], [-0.01, 0.0, 0.0]];
        let g = grid_sample(pts.iter().copied(), 0.05, None);
        assert_eq!(g.kept, vec![0, 2, 3]);
        assert_eq!(g.origin, [-1, 0, 0]);
        assert_eq!(g.grid_coord, vec![[1, 0, 0], [2, 0, 0], [0, 0, 0]]);
        assert_eq!(g.inverse, vec![0, 0, 1, 2]);
        let mut rng = Rng::new(1);
        let mut seen = [0usize; 2];
        for _ in 0..2000 {
            let g = grid_sample(pts.iter().copied(), 0.05, Some(&mut rng));
            seen[g.kept[0]] += 1;
        }
        assert!(seen[0] > 800 && seen[1] > 800, "{seen:?}");
        assert_eq!(unkey_b(key_b(7, 1, 65535, 3)), (7, 1, 65535, 3));
    }
}
