//! Multiply-add count of one PTv3 forward on a built [`Hierarchy`], from the level sizes, the kernel
//! maps' pair counts and the patch layout (a FLOP is a multiply or an add: one multiply-add = 2).
//! Benchmarks divide it by a measured GEMM rate to state the floor a forward cannot beat on a
//! machine; the backward costs about twice the forward's FLOPs (input and weight gradients).
//! Norms, activations, gathers and the softmax are not counted (memory-bound, a few FLOPs a value).
use crate::error::Result;
use crate::nn::ptv3::config::{Ptv3Config, Ptv3Mode};
use crate::nn::ptv3::level::{Hierarchy, SparseLevel};

/// FLOPs of one forward by kind of work.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct FlopCount {
    /// Dense layers: qkv, attention projection, MLP, xCPE linear, pooling / unpooling projections.
    pub linear: f64,
    /// `softmax(QKᵀ)V` inside the patches: `4 · C · Σ_patches queries · keys` per block (a padded last
    /// patch computes only the rows it owns).
    pub attention: f64,
    /// Sparse convolutions as executed by pairs: `2 · pairs · C_in · C_out` (the centre offset's N
    /// identity pairs included).
    pub sparse_conv: f64,
}

impl FlopCount {
    pub fn total(&self) -> f64 {
        self.linear + self.attention + self.sparse_conv
    }
}

/// One block of width `c` at `level` (patch `k`, MLP ratio `r`, xCPE kernel `cpe`).
fn block(level: &SparseLevel, c: f64, k: i64, r: f64, cpe: usize) -> Result<FlopCount> {
    let n = level.len() as f64;
    let g = level.patches(k)?;
    let sq: f64 = g.num_full as f64 * (g.k * g.k) as f64
        + g.tails.iter().map(|&(_, r)| (r * g.k) as f64).sum::<f64>()
        + g.short.iter().map(|&(_, l)| (l * l) as f64).sum::<f64>();
    let pairs = level.kmap(cpe)?.num_pairs() as f64; // identity included
    Ok(FlopCount {
        // xCPE linear C², qkv 3C², projection C², MLP 2·rC².
        linear: 2.0 * n * c * c * (1.0 + 3.0 + 1.0 + 2.0 * r),
        attention: 4.0 * c * sq,
        sparse_conv: 2.0 * pairs * c * c,
    })
}

fn add(a: &mut FlopCount, b: FlopCount) {
    a.linear += b.linear;
    a.attention += b.attention;
    a.sparse_conv += b.sparse_conv;
}

/// FLOPs of `cfg`'s forward on hierarchy `h` (built for the same number of stages).
pub fn forward_flops(cfg: &Ptv3Config, h: &Hierarchy) -> Result<FlopCount> {
    let mut f = FlopCount::default();
    let l0 = &h.levels[0];
    let stem_pairs = l0.kmap(cfg.stem_kernel)?.num_pairs() as f64;
    f.sparse_conv += 2.0 * stem_pairs * cfg.in_channels as f64 * cfg.enc_channels[0] as f64;
    for s in 0..cfg.num_stages() {
        let lv = &h.levels[s];
        let c = cfg.enc_channels[s] as f64;
        if s > 0 {
            // Pooling: Linear(C_{s−1} → C_s) on the finer level's rows, then the max.
            f.linear += 2.0 * h.levels[s - 1].len() as f64 * cfg.enc_channels[s - 1] as f64 * c;
        }
        for _ in 0..cfg.enc_depths[s] {
            add(&mut f, block(lv, c, cfg.enc_patch_size[s], cfg.mlp_ratio, cfg.cpe_kernel)?);
        }
    }
    if cfg.mode == Ptv3Mode::EncoderDecoder {
        let last = cfg.num_stages() - 1;
        for s in (0..last).rev() {
            let c_in = if s + 1 == last { cfg.enc_channels[last] } else { cfg.dec_channels[s + 1] } as f64;
            let c = cfg.dec_channels[s] as f64;
            // Unpooling: Linear(coarse → C) on the coarse rows, Linear(skip → C) on the fine rows.
            f.linear += 2.0 * h.levels[s + 1].len() as f64 * c_in * c;
            f.linear += 2.0 * h.levels[s].len() as f64 * cfg.enc_channels[s] as f64 * c;
            for _ in 0..cfg.dec_depths[s] {
                add(&mut f, block(&h.levels[s], c, cfg.dec_patch_size[s], cfg.mlp_ratio, cfg.cpe_kernel)?);
            }
        }
    }
    Ok(f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kmap::KernelMap;
    use crate::nn::ptv3::level::ShufflePlan;
    use crate::nn::ptv3::PointBatch;
    use crate::util::rng::Rng;
    use tch::Device;

    /// One stage, one block, encoder-only: every term written out by hand from N, the pair counts
    /// and the single short patch (N < K).
    #[test]
    fn one_block_by_hand() {
        let grid: Vec<[i32; 3]> = (0..6).flat_map(|x| (0..5).map(move |y| [x, y, (x + y) % 2])).collect();
        let n = grid.len();
        let coord: Vec<[f32; 3]> = grid.iter().map(|g| [g[0] as f32, g[1] as f32, g[2] as f32]).collect();
        let b = PointBatch::from_rows(&vec![0.0; n * 2], 2, &coord, &grid, &[n], Device::Cpu).unwrap();
        let cfg = Ptv3Config {
            in_channels: 2,
            enc_depths: vec![1],
            enc_channels: vec![8],
            enc_num_head: vec![2],
            enc_patch_size: vec![64],
            mode: Ptv3Mode::EncoderOnly { up_cast_level: 0 },
            ..Ptv3Config::tiny()
        };
        let h = Hierarchy::build(&b, 1, &cfg.orders, ShufflePlan::NEVER, cfg.kmap, &mut Rng::new(0), None).unwrap();
        let f = forward_flops(&cfg, &h).unwrap();
        // Pairs counted independently with the host builder: the listed pairs plus N for the centre.
        let g64: Vec<[i64; 3]> = grid.iter().map(|g| [g[0] as i64, g[1] as i64, g[2] as i64]).collect();
        let p = |k| KernelMap::submanifold_hash(&vec![0; n], &g64, k, Device::Cpu).unwrap().counts.iter().sum::<i64>() as f64;
        let (nf, c) = (n as f64, 8.0);
        assert_eq!(f.sparse_conv, 2.0 * (p(5) + nf) * 2.0 * c + 2.0 * (p(3) + nf) * c * c);
        assert_eq!(f.attention, 4.0 * c * nf * nf);
        assert_eq!(f.linear, 2.0 * nf * c * c * (1.0 + 3.0 + 1.0 + 8.0));
    }
}
