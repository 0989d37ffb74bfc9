//! CenterPoint's sparse CNN as a self-supervised encoder: its features at PTv3's loss cells, so
//! that the pretraining objective (GhostPoint trained directly on the CNN) and distillation into it
//! read the CNN exactly as they read PTv3's up-cast output.
//!
//! The matching rule between the CNN's anisotropic, strided grids and the 0.2 m loss cells: each
//! point the CNN sees takes the hypercolumn of its voxel — the features of `x_conv1` … `x_conv4` and
//! of the encoded tensor at the cells the strided convs compute from that voxel ([`Strided`]), zero
//! where a level has no active cell there — and a loss cell's feature is the mean over its points
//! ([`Hypercolumns`]). Cells are keyed as PTv3 keys its up-cast cells, so teacher and student rows
//! join by key. [assumed: the paper gives no rule.]
use crate::data::scan::POINT_FEATS;
use crate::error::{Error, Result};
use crate::geom::hash::FxHashMap;
use crate::geom::voxel::key_b;
use crate::nn::ptv3::Upcast;
use crate::nn::spunet::{SpUnet, SpUnetConfig, SpUnetOutput, SparseTensor};
use crate::ssl::objective::{LossGrid, ViewInput};
use tch::{Kind, Tensor};

/// Hypercolumn width: Σ channels of conv1 … conv4 + conv_out (16 + 32 + 64 + 128 + 128 = 368).
pub fn hypercolumn_channels(cnn: &SpUnetConfig) -> i64 {
    cnn.channels.iter().sum::<i64>() + cnn.channels[3]
}

/// The CNN on the `seen` points of `views`, as an up-cast output at `g`'s loss cells: `feat`
/// `[N, 368]` pooled hypercolumns, `grid` the cells, `coord` their points' mean, `batch`, `key`;
/// `point_to_voxel` is left empty (no reader uses it for the CNN).
pub fn cnn_upcast(cnn: &SpUnet, views: &[ViewInput], g: LossGrid, seen: Seen, train: bool, dev: tch::Device) -> Result<Upcast> {
    let h = Hypercolumns::of_views(views, &cnn.cfg, g, seen)?;
    let m = h.voxel_cells.len() as i64;
    let feat = Tensor::from_slice(&h.voxel_feat).view([m, POINT_FEATS as i64]).to_device(dev);
    let cells: Vec<i64> = h.voxel_cells.iter().flatten().copied().collect();
    let cells = Tensor::from_slice(&cells).view([m, 4]).to_device(dev);
    let out = cnn.forward(&feat, &cells.select(1, 0), &cells.narrow(1, 1, 3), train)?;
    let n = h.keys.len() as i64;
    let grid: Vec<i64> = h.cells.iter().flat_map(|c| c.map(|x| x as i64)).collect();
    let coord: Vec<f32> = h.coord.iter().flatten().copied().collect();
    Ok(Upcast {
        level: g.stride.trailing_zeros() as usize,
        feat: h.pool(&out, dev)?,
        grid: Tensor::from_slice(&grid).view([n, 3]).to_device(dev),
        coord: Tensor::from_slice(&coord).view([n, 3]).to_device(dev),
        batch: Tensor::from_slice(&h.batch).to_device(dev),
        key: Tensor::from_slice(&h.keys).to_device(dev),
        point_to_voxel: Tensor::zeros([0], (Kind::Int64, dev)),
    })
}

/// Which points of a view the CNN sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// The student's: the view's visible points.
    Visible,
    /// The teacher's: every point.
    All,
}

/// Each seen point's CNN voxel and loss cell, and the loss cells (V^vis or V^o).
#[derive(Debug, Clone, PartialEq)]
pub struct Hypercolumns {
    /// Per kept point (inside the CNN's range): its voxel row and its loss-cell row.
    pub voxel_of_point: Vec<i64>,
    pub cell_of_point: Vec<i64>,
    /// Loss-cell keys (PTv3's up-cast key encoding, [`key_b`] of `grid >> level`), in order of first
    /// appearance; only cells with a point inside the CNN's range.
    pub keys: Vec<i64>,
    /// Per loss cell: its cell `grid >> level`, its view, the mean of its points' coordinates.
    pub cells: Vec<[i32; 3]>,
    pub batch: Vec<i64>,
    pub coord: Vec<[f32; 3]>,
    /// The CNN input: `[M][C]` mean-VFE features, `(b, z, y, x)` cells.
    pub voxel_feat: Vec<f32>,
    pub voxel_cells: Vec<[i64; 4]>,
}

impl Hypercolumns {
    /// The `seen` points of `views` voxelized on the CNN's grid (in view order, first appearance),
    /// with the bookkeeping that maps CNN voxels to the loss cells (`g`'s stride).
    pub fn of_views(views: &[ViewInput], cnn: &SpUnetConfig, g: LossGrid, seen: Seen) -> Result<Hypercolumns> {
        let level = g.stride.trailing_zeros();
        let mut h = Hypercolumns {
            voxel_of_point: vec![],
            cell_of_point: vec![],
            keys: vec![],
            cells: vec![],
            batch: vec![],
            coord: vec![],
            voxel_feat: vec![],
            voxel_cells: vec![],
        };
        let mut cell_row: FxHashMap<i64, i64> = FxHashMap::default();
        let mut sums: Vec<[f64; 4]> = Vec::new(); // Σ x, Σ y, Σ z, n per loss cell
        for (b, v) in views.iter().enumerate() {
            let pts: Vec<usize> = (0..v.points.len()).filter(|&i| seen == Seen::All || v.visible[i]).collect();
            let flat: Vec<f32> = pts.iter().flat_map(|&i| v.points[i]).collect();
            let vox = cnn.grid().voxelize(&flat, POINT_FEATS, cnn.max_points_per_voxel, cnn.max_voxels)?;
            let base = h.voxel_cells.len() as i64;
            let slot: FxHashMap<[i32; 3], i64> = vox.coords.iter().enumerate().map(|(j, c)| (*c, base + j as i64)).collect();
            for (f, c) in vox.features.iter().zip(&vox.coords) {
                h.voxel_feat.extend_from_slice(f);
                h.voxel_cells.push([b as i64, c[0] as i64, c[1] as i64, c[2] as i64]);
            }
            for &i in &pts {
                let p = v.points[i];
                let zyx = cnn.grid().cell_of([p[0], p[1], p[2]]);
                // Outside the CNN's range, or in a voxel beyond `max_voxels`: no student feature.
                let Some(&row) = zyx.and_then(|c| slot.get(&c)) else { continue };
                let c = v.grid[i].map(|x| x >> level);
                let key = key_b(b as u32, c[0], c[1], c[2]) as i64;
                let next = cell_row.len() as i64;
                let cell = *cell_row.entry(key).or_insert_with(|| {
                    h.keys.push(key);
                    h.cells.push(c);
                    h.batch.push(b as i64);
                    sums.push([0.0; 4]);
                    next
                });
                let s = &mut sums[cell as usize];
                for a in 0..3 {
                    s[a] += p[a] as f64;
                }
                s[3] += 1.0;
                h.voxel_of_point.push(row);
                h.cell_of_point.push(cell);
            }
        }
        if h.keys.is_empty() {
            return Err(Error::data("CNN batch", "no point of the views lies in the CNN's point_cloud_range"));
        }
        h.coord = sums.iter().map(|s| [0, 1, 2].map(|a| (s[a] / s[3]) as f32)).collect();
        Ok(h)
    }

    /// `[n_cells, Σ C]`: per loss cell the mean over its points of their voxels' hypercolumns.
    pub fn pool(&self, out: &SpUnetOutput, dev: tch::Device) -> Result<Tensor> {
        let mut levels: Vec<&SparseTensor> = out.x_conv.iter().collect();
        levels.push(&out.encoded);
        let mut cells = self.voxel_cells.clone(); // (b, z, y, x) at conv1's resolution
        let mut cols = Vec::with_capacity(levels.len());
        for (l, st) in levels.iter().enumerate() {
            let conv = match l {
                0 => None,
                1 | 2 => Some(Strided::Conv),
                3 => Some(Strided::Conv4),
                _ => Some(Strided::ConvOut),
            };
            if let Some(conv) = conv {
                cells = cells.iter().map(|c| conv.parent(*c, st.shape)).collect();
            }
            cols.push(gather_rows(st, &cells)?);
        }
        let hyper = Tensor::cat(&cols, 1); // [M, Σ C], rows = conv1 voxels
        let n = self.keys.len() as i64;
        let vox = Tensor::from_slice(&self.voxel_of_point).to_device(dev);
        let cell = Tensor::from_slice(&self.cell_of_point).to_device(dev);
        let sum = Tensor::zeros([n, hyper.size()[1]], (Kind::Float, dev)).index_add(0, &cell, &hyper.index_select(0, &vox));
        let count = Tensor::zeros([n], (Kind::Float, dev)).index_add(0, &cell, &Tensor::ones_like(&cell).to_kind(Kind::Float));
        Ok(sum / count.unsqueeze(1))
    }
}

/// The strided convs between the CNN's levels.
#[derive(Debug, Clone, Copy)]
enum Strided {
    /// conv2, conv3: k3, s2, p1 on every axis.
    Conv,
    /// conv4: k3, s2, p (0, 1, 1).
    Conv4,
    /// conv_out: k (3, 1, 1), s (2, 1, 1), p0.
    ConvOut,
}

impl Strided {
    /// The output cell computed from input cell `c` (b, z, y, x): on a p1 axis o = (i + 1) div 2, whose
    /// window 2o − 1 … 2o + 1 holds i; on a p0 axis o = i div 2 (window 2o … 2o + 2). Clamped into the
    /// output shape `to`: the topmost input layer of a p0 axis may have no output, and then the lookup
    /// finds no active cell and the level contributes zeros.
    fn parent(self, c: [i64; 4], to: [i64; 3]) -> [i64; 4] {
        let p1 = |i: i64, a: usize| ((i + 1).div_euclid(2)).clamp(0, to[a] - 1);
        let p0 = |i: i64, a: usize| i.div_euclid(2).clamp(0, to[a] - 1);
        match self {
            Strided::Conv => [c[0], p1(c[1], 0), p1(c[2], 1), p1(c[3], 2)],
            Strided::Conv4 => [c[0], p0(c[1], 0), p1(c[2], 1), p1(c[3], 2)],
            Strided::ConvOut => [c[0], p0(c[1], 0), c[2], c[3]],
        }
    }
}

/// Rows of `st` at `cells` (b, z, y, x); a zero row where `st` has no active cell.
fn gather_rows(st: &SparseTensor, cells: &[[i64; 4]]) -> Result<Tensor> {
    let b = crate::ssl::objective::vec_i64(&st.batch);
    let g = crate::ssl::objective::rows3_i64(&st.grid);
    let index: FxHashMap<[i64; 4], i64> =
        b.iter().zip(&g).enumerate().map(|(r, (&bb, c))| ([bb, c[0], c[1], c[2]], r as i64)).collect();
    let zero = b.len() as i64;
    let rows: Vec<i64> = cells.iter().map(|c| index.get(c).copied().unwrap_or(zero)).collect();
    let c = st.feat.size2()?.1;
    let padded = Tensor::cat(&[st.feat.shallow_clone(), Tensor::zeros([1, c], (st.feat.kind(), st.feat.device()))], 0);
    Ok(padded.index_select(0, &Tensor::from_slice(&rows).to_device(st.feat.device())))
}

#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use crate::util::rng::Rng;

    /// The tiny CNN grid (0.1 × 0.1 × 0.2 m over ±51.2 m × [−5, 3]: 1024 × 1024 × 41).
    pub fn cnn() -> SpUnetConfig {
        SpUnetConfig {
            voxel_size: [0.1, 0.1, 0.2],
            point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0],
            ..Default::default()
        }
    }

    /// `n` grid-sampled points in a 3 m × 2 m × 1.5 m block at (10, −5, 0), with input cells
    /// floor(p / 0.05) − origin (origin (−1200, −1200, −200), so they are ≥ 0 as a view's are);
    /// every third point masked.
    pub fn view(n: usize, seed: u64) -> ViewInput {
        let mut rng = Rng::new(seed);
        let mut seen = std::collections::HashSet::new();
        let (mut points, mut grid) = (Vec::new(), Vec::new());
        while points.len() < n {
            let p = [10.0 + rng.range(0.0, 3.0) as f32, -5.0 + rng.range(0.0, 2.0) as f32, rng.range(0.0, 1.5) as f32];
            let g = [
                ((p[0] + 60.0) / 0.05).floor() as i32,
                ((p[1] + 60.0) / 0.05).floor() as i32,
                ((p[2] + 10.0) / 0.05).floor() as i32,
            ];
            if seen.insert(g) {
                points.push([p[0], p[1], p[2], 0.5, 0.0]);
                grid.push(g);
            }
        }
        let visible = (0..n).map(|i| i % 3 != 0).collect();
        ViewInput { points, grid, origin: [-1200, -1200, -200], visible, transform: Default::default(), boxes: vec![], key: seed }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{cnn, view};
    use super::*;
    use crate::nn::ptv3::config::Ptv3Mode;
    use crate::nn::ptv3::{PointBatch, Ptv3Config};
    use crate::util::rng::Rng;
    use tch::{nn, Device};

    #[test]
    fn strided_parents_are_the_cells_the_cnn_computes() {
        // By hand: z 25 → (26 div 2) 13 → 7 → conv4 p0: 3 → conv_out p0: 1; y 512 → 256 → 128 → 64 → 64;
        // x 612 → 306 → 153 → 77 → 77 (odd 153: the window 2·77 − 1 … 2·77 + 1 holds it).
        let mut c = [0, 25, 512, 612];
        let want = [[0, 13, 256, 306], [0, 7, 128, 153], [0, 3, 64, 77], [0, 1, 64, 77]];
        for (s, w) in [Strided::Conv, Strided::Conv, Strided::Conv4, Strided::ConvOut].into_iter().zip(want) {
            c = s.parent(c, [41, 1024, 1024]);
            assert_eq!(c, w);
        }
        // Against the CNN's own strided kernel maps: every voxel's chain lands on active cells.
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = SpUnet::new(&vs.root(), &cnn()).unwrap();
        let v = view(1500, 1);
        let h =
            Hypercolumns::of_views(std::slice::from_ref(&v), &cnn(), LossGrid { voxel: 0.05, stride: 4 }, Seen::Visible).unwrap();
        let m = h.voxel_cells.len() as i64;
        let feat = Tensor::from_slice(&h.voxel_feat).view([m, 5]);
        let cells: Vec<i64> = h.voxel_cells.iter().flatten().copied().collect();
        let cells = Tensor::from_slice(&cells).view([m, 4]);
        let out = tch::no_grad(|| net.forward(&feat, &cells.select(1, 0), &cells.narrow(1, 1, 3), false)).unwrap();
        let mut levels: Vec<&SparseTensor> = out.x_conv.iter().collect();
        levels.push(&out.encoded);
        let mut chain = h.voxel_cells.clone();
        for (l, st) in levels.iter().enumerate().skip(1) {
            let s = [Strided::Conv, Strided::Conv, Strided::Conv4, Strided::ConvOut][l - 1];
            chain = chain.iter().map(|c| s.parent(*c, st.shape)).collect();
            let b = crate::ssl::objective::vec_i64(&st.batch);
            let g = crate::ssl::objective::rows3_i64(&st.grid);
            let active: std::collections::HashSet<[i64; 4]> = b.iter().zip(&g).map(|(&b, c)| [b, c[0], c[1], c[2]]).collect();
            assert!(chain.iter().all(|c| active.contains(c)), "level {l}: a parent cell is not active");
        }
    }

    /// The CNN's loss cells are PTv3's: seeing every point they are exactly the up-cast cells (keys
    /// and mean coordinates) PTv3 computes; seeing the visible points, a subset; each cell's pooled
    /// feature is the mean of its points' voxel hypercolumns.
    #[test]
    fn cnn_cells_are_ptv3s_up_cast_cells() {
        let v = view(1200, 2);
        let g = LossGrid { voxel: 0.05, stride: 4 };
        let masked = Hypercolumns::of_views(std::slice::from_ref(&v), &cnn(), g, Seen::Visible).unwrap();
        let all = Hypercolumns::of_views(std::slice::from_ref(&v), &cnn(), g, Seen::All).unwrap();
        let model = Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 2 });
        let vs = nn::VarStore::new(Device::Cpu);
        let enc = crate::nn::ptv3::Ptv3::new(&vs.root(), &model).unwrap();
        let pb = PointBatch::from_parts(&v.points, &v.grid, &[v.points.len()], Device::Cpu).unwrap();
        let up = tch::no_grad(|| enc.forward(&pb, &mut Rng::new(0), false)).unwrap().upcast.unwrap();
        let mut t: Vec<i64> = crate::ssl::objective::vec_i64(&up.key);
        t.sort();
        let mut s = all.keys.clone();
        s.sort();
        assert_eq!(s, t, "every point seen: the same cells as PTv3's up-cast");
        let t_coord = crate::ssl::objective::rows3(&up.coord);
        let t_keys = crate::ssl::objective::vec_i64(&up.key);
        for (k, c) in t_keys.iter().zip(&t_coord) {
            let j = all.keys.iter().position(|x| x == k).unwrap();
            // Ours is the flat mean of the cell's points; PTv3's the mean of its children's means
            // (level by level): both inside the 0.2 m cell, within a few cm of each other.
            let lo = g.centre(all.cells[j].map(|x| x as i64), v.origin).map(|x| x - 0.1);
            assert!((0..3).all(|a| (all.coord[j][a] - c[a]).abs() < 0.05), "cell {k}: {:?} vs {c:?}", all.coord[j]);
            assert!((0..3).all(|a| all.coord[j][a] >= lo[a] - 1e-4 && all.coord[j][a] <= lo[a] + 0.2 + 1e-4));
        }
        assert!(masked.keys.len() < all.keys.len() && masked.keys.iter().all(|k| t.binary_search(k).is_ok()));
        assert_eq!(masked.voxel_of_point.len(), v.points.len() - v.points.len().div_ceil(3), "every visible point is in range");

        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = SpUnet::new(&vs.root(), &cnn()).unwrap();
        let u = tch::no_grad(|| cnn_upcast(&net, std::slice::from_ref(&v), g, Seen::Visible, true, Device::Cpu)).unwrap();
        assert_eq!(crate::ssl::objective::vec_i64(&u.key), masked.keys);
        let f = u.feat;
        assert_eq!(f.size(), vec![masked.keys.len() as i64, 16 + 32 + 64 + 128 + 128]);
        // Cell 0 by hand: the mean of the first conv1 voxel columns of its points.
        let rows: Vec<i64> =
            (0..masked.cell_of_point.len()).filter(|&i| masked.cell_of_point[i] == 0).map(|i| masked.voxel_of_point[i]).collect();
        let conv1 = {
            let m = masked.voxel_cells.len() as i64;
            let feat = Tensor::from_slice(&masked.voxel_feat).view([m, 5]);
            let cells: Vec<i64> = masked.voxel_cells.iter().flatten().copied().collect();
            let cells = Tensor::from_slice(&cells).view([m, 4]);
            tch::no_grad(|| net.forward(&feat, &cells.select(1, 0), &cells.narrow(1, 1, 3), true)).unwrap().x_conv[0]
                .feat
                .shallow_clone()
        };
        let want = conv1.index_select(0, &Tensor::from_slice(&rows)).mean_dim([0].as_slice(), false, Kind::Float);
        let got = f.get(0).narrow(0, 0, 16);
        assert!((got - want).abs().max().double_value(&[]) < 1e-5);
        // Nothing seen in range: an error naming the key, not an empty tensor.
        let none = ViewInput { visible: vec![false; v.points.len()], ..v.clone() };
        let e = Hypercolumns::of_views(std::slice::from_ref(&none), &cnn(), g, Seen::Visible).unwrap_err();
        assert!(e.to_string().contains("point_cloud_range"), "{e}");
    }
}
