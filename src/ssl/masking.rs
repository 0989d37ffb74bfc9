//! Block masking (DOS "observable" masking): the 0.05 m grid is cut into cubic cells of
//! `mask_size` metres aligned to the grid (cell = grid_coord / (mask_size / grid)), and a fraction
//! `ratio` of the occupied cells is masked. Masked points are dropped from the student's input. Because
//! a cell is a whole number of 0.2 m loss voxels (20 = 5 × 4 grid steps for 1 m), every loss voxel is
//! either fully visible or fully masked, so V^vis ⊆ V^o exactly.
use crate::error::{Error, Result};
use crate::util::rng::Rng;

#[derive(Debug, Clone)]
pub struct BlockMask {
    /// Per input point: kept in the student view.
    pub visible: Vec<bool>,
    pub cells: usize,
    pub masked_cells: usize,
}

/// `cell` = mask cell edge in grid steps (20 for 1 m at 0.05 m); it must be a multiple of
/// `loss_stride` (4: the 0.2 m loss level) so that loss voxels never straddle cells.
pub fn block_mask(grid: &[[i32; 3]], cell: i32, loss_stride: i32, ratio: f64, rng: &mut Rng) -> Result<BlockMask> {
    if cell <= 0 || cell % loss_stride != 0 {
        return Err(Error::config(
            "ssl.mask_size",
            format!("the mask cell ({cell} grid steps) must be a positive multiple of the loss stride ({loss_stride})"),
        ));
    }
    let cells_of: Vec<[i32; 3]> =
        grid.iter().map(|g| [g[0].div_euclid(cell), g[1].div_euclid(cell), g[2].div_euclid(cell)]).collect();
    // Sorted unique cells: the choice depends on the set of points, not their order.
    let mut uniq = cells_of.clone();
    uniq.sort_unstable();
    uniq.dedup();
    let n_mask = (ratio * uniq.len() as f64).floor() as usize;
    let perm = rng.permutation(uniq.len());
    let mut masked = vec![false; uniq.len()];
    for &p in &perm[..n_mask] {
        masked[p] = true;
    }
    let visible = cells_of.iter().map(|c| !masked[uniq.binary_search(c).expect("cell is in the unique list")]).collect();
    Ok(BlockMask { visible, cells: uniq.len(), masked_cells: n_mask })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masks_whole_cells_at_the_ratio_and_loss_voxels_never_straddle() {
        let mut grid = Vec::new();
        for x in 0..100 {
            for y in 0..60 {
                grid.push([x, y, (x * y) % 7]);
            }
        }
        let m = block_mask(&grid, 20, 4, 0.6, &mut Rng::new(3)).unwrap();
        assert_eq!(m.cells, 5 * 3);
        assert_eq!(m.masked_cells, 9);
        let mut voxel_state = std::collections::HashMap::new();
        for (g, v) in grid.iter().zip(&m.visible) {
            let key = [g[0] / 4, g[1] / 4, g[2] / 4];
            assert_eq!(*voxel_state.entry(key).or_insert(*v), *v, "voxel {key:?} is partly masked");
        }
        let vis = m.visible.iter().filter(|v| **v).count() as f64 / grid.len() as f64;
        assert!((vis - 6.0 / 15.0).abs() < 0.05, "{vis}");
        assert!(block_mask(&grid, 10, 4, 0.6, &mut Rng::new(0)).is_err());
        // Order independence: shuffled input, same seed, same cells masked.
        let mut rev = grid.clone();
        rev.reverse();
        let m2 = block_mask(&rev, 20, 4, 0.6, &mut Rng::new(3)).unwrap();
        let a: Vec<bool> = m.visible.clone();
        let mut b = m2.visible.clone();
        b.reverse();
        assert_eq!(a, b);
    }
}
