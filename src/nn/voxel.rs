//! Voxel hashing on tensors: 64-bit keys with the batch index in the high bits (the layout of
//! [`crate::geom::voxel::key_b`]: `batch << 48 | x << 32 | y << 16 | z`, 16 bits an axis), unique /
//! inverse / counts, and a host-side FxHash index of the same keys (kernel maps on CPU).
//!
//! Keys are linear in each field as long as no field leaves `[0, 2^16)`: adding a packed offset to a key
//! gives the key of the shifted cell. Callers add a `margin` to every axis so that shifts by up to
//! `±margin` stay inside the field; [`MAX_LOCAL_COORD`] bounds the coordinates accordingly.
use crate::error::{Error, Result};
use crate::geom::hash::{map_with_capacity, FxHashMap};
use crate::geom::voxel::key_b;
use tch::{Kind, Tensor};

/// Margin added to every axis inside kernel-map keys: supports kernels up to 5 (offsets ±2).
pub const KEY_MARGIN: i64 = 2;
/// Largest local grid coordinate on any axis (so that `coord + 2·margin` fits 16 bits).
pub const MAX_LOCAL_COORD: i64 = 0xFFFF - 2 * KEY_MARGIN;
/// Largest number of samples in a batch (batch index in 15 bits keeps keys non-negative as i64).
pub const MAX_BATCH: usize = 1 << 15;

/// Pack `(batch [N] i64, grid [N,3] i64)` into int64 keys, adding `margin` to each axis.
pub fn pack_keys(batch: &Tensor, grid: &Tensor, margin: i64) -> Result<Tensor> {
    let g = grid.f_to_kind(Kind::Int64)?;
    let b = batch.f_to_kind(Kind::Int64)?;
    let x = g.f_select(1, 0)?.f_add_scalar(margin)?;
    let y = g.f_select(1, 1)?.f_add_scalar(margin)?;
    let z = g.f_select(1, 2)?.f_add_scalar(margin)?;
    Ok(b.f_mul_scalar(1i64 << 48)?.f_add(&x.f_mul_scalar(1i64 << 32)?)?.f_add(&y.f_mul_scalar(1i64 << 16)?)?.f_add(&z)?)
}

/// Inverse of [`pack_keys`]: `(batch [N], grid [N,3])`, subtracting `margin`.
pub fn unpack_keys(keys: &Tensor, margin: i64) -> Result<(Tensor, Tensor)> {
    let b = keys.f_bitwise_right_shift_tensor_scalar(48)?;
    let field = |s: i64| -> Result<Tensor> {
        Ok(keys.f_bitwise_right_shift_tensor_scalar(s)?.f_bitwise_and(0xFFFFi64)?.f_sub_scalar(margin)?)
    };
    let grid = Tensor::f_stack(&[field(32)?, field(16)?, field(0)?], 1)?;
    Ok((b, grid))
}

/// Packed offset `(dx, dy, dz)` to add to a key.
#[inline]
pub fn packed_delta(d: [i64; 3]) -> i64 {
    (d[0] << 32) + (d[1] << 16) + d[2]
}

/// Host keys with the same packing as [`pack_keys`].
pub fn host_keys(batch: &[i64], grid: &[[i64; 3]], margin: i64) -> Vec<u64> {
    batch
        .iter()
        .zip(grid)
        .map(|(&b, g)| key_b(b as u32, (g[0] + margin) as i32, (g[1] + margin) as i32, (g[2] + margin) as i32))
        .collect()
}

/// `torch.unique(keys, sorted, return_inverse, return_counts)`.
#[derive(Debug)]
pub struct Unique {
    /// `[M]` sorted unique keys.
    pub keys: Tensor,
    /// `[N]` index into `keys` of every input key.
    pub inverse: Tensor,
    /// `[M]` occurrences of each unique key.
    pub counts: Tensor,
}

pub fn unique(keys: &Tensor) -> Result<Unique> {
    let (k, inv, c) = keys.f_internal_unique2(true, true, true)?;
    Ok(Unique { keys: k, inverse: inv.f_view([-1])?, counts: c })
}

/// Grid sampling on tensors (§D1, GPU path): one representative per occupied voxel.
#[derive(Debug)]
pub struct VoxelSample {
    /// `[M]` sorted voxel keys (`pack_keys` layout, margin 0).
    pub keys: Tensor,
    /// `[M]` representative row of each voxel: its lowest row index (callers wanting a random
    /// representative shuffle the rows first).
    pub kept: Tensor,
    /// `[N]` voxel of every row (to map voxel outputs back to all points).
    pub inverse: Tensor,
    /// `[M]` rows per voxel.
    pub counts: Tensor,
}

/// Group rows `(batch [N], grid [N,3])` (non-negative grid below 2^16) into voxels.
pub fn voxel_sample(batch: &Tensor, grid: &Tensor) -> Result<VoxelSample> {
    let n = grid.size()[0];
    let u = unique(&pack_keys(batch, grid, 0)?)?;
    let m = u.keys.size1()?;
    let rows = Tensor::f_arange(n, (Kind::Int64, grid.device()))?;
    let kept =
        Tensor::f_full([m], n, (Kind::Int64, grid.device()))?.f_internal_scatter_reduce(0, &u.inverse, &rows, "amin", true)?;
    Ok(VoxelSample { keys: u.keys, kept, inverse: u.inverse, counts: u.counts })
}

/// murmur3's 64-bit finaliser: a bijection that spreads every input bit over the low bits.
/// `FxHasher` is a single multiply, whose low output bits depend only on the low input bits; packed
/// voxel keys vary little in their low bits (z), which piles them into a few hashbrown buckets. Keys
/// are mixed before they enter the map (a bijection, so no collisions are introduced).
#[inline]
pub fn fmix64(mut k: u64) -> u64 {
    k ^= k >> 33;
    k = k.wrapping_mul(0xff51_afd7_ed55_8ccd);
    k ^= k >> 33;
    k = k.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    k ^ (k >> 33)
}

/// Host hash index: key → row.
pub struct HashIndex {
    map: FxHashMap<u64, u32>,
}

impl HashIndex {
    /// Fails when two rows share a key (duplicate voxels).
    pub fn new(keys: &[u64]) -> Result<Self> {
        let mut map = map_with_capacity(keys.len());
        for (i, &k) in keys.iter().enumerate() {
            if let Some(j) = map.insert(fmix64(k), i as u32) {
                return Err(Error::runtime(format!("duplicate voxel key {k:#x} at rows {j} and {i}")));
            }
        }
        Ok(HashIndex { map })
    }
    #[inline]
    pub fn get(&self, k: u64) -> Option<u32> {
        self.map.get(&fmix64(k)).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn keys_round_trip_match_host_and_offsets_are_linear() {
        let grid = vec![[0i64, 0, 0], [5, 65000, 3], [17, 2, 9]];
        let batch = vec![0i64, 3, 1];
        let gt = Tensor::from_slice2(&grid).to_device(Device::Cpu);
        let bt = Tensor::from_slice(&batch);
        let k = pack_keys(&bt, &gt, KEY_MARGIN).unwrap();
        let host: Vec<i64> = host_keys(&batch, &grid, KEY_MARGIN).into_iter().map(|v| v as i64).collect();
        assert_eq!(Vec::<i64>::try_from(&k).unwrap(), host);
        let (b2, g2) = unpack_keys(&k, KEY_MARGIN).unwrap();
        assert_eq!(Vec::<i64>::try_from(&b2).unwrap(), batch);
        assert!(g2.equal(&gt));
        // Shifting a key by a packed offset = key of the shifted cell.
        let shifted = k.get(2).int64_value(&[]) + packed_delta([-2, 1, -2]);
        assert_eq!(shifted as u64, key_b(1, 17 - 2 + 2, 2 + 1 + 2, 9 - 2 + 2));
        let u = unique(&Tensor::from_slice(&[5i64, 3, 5, 9, 3])).unwrap();
        assert_eq!(Vec::<i64>::try_from(&u.keys).unwrap(), vec![3, 5, 9]);
        assert_eq!(Vec::<i64>::try_from(&u.inverse).unwrap(), vec![1, 0, 1, 2, 0]);
        assert_eq!(Vec::<i64>::try_from(&u.counts).unwrap(), vec![2, 2, 1]);
        assert!(HashIndex::new(&[1, 2, 1]).is_err());
        // Tensor grid sampling: rows 0 and 2 share a voxel, so do 1 and 3 (same batch).
        let g = Tensor::from_slice2(&[[1i64, 2, 3], [0, 0, 0], [1, 2, 3], [0, 0, 0], [0, 0, 0]]);
        let b = Tensor::from_slice(&[0i64, 1, 0, 1, 0]);
        let vsmp = voxel_sample(&b, &g).unwrap();
        assert_eq!(Vec::<i64>::try_from(&vsmp.kept).unwrap(), vec![4, 0, 1]);
        assert_eq!(Vec::<i64>::try_from(&vsmp.inverse).unwrap(), vec![1, 2, 1, 2, 0]);
        assert_eq!(Vec::<i64>::try_from(&vsmp.counts).unwrap(), vec![1, 2, 2]);
    }
}
