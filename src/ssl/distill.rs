//! Distillation of a frozen pretrained PTv3 teacher into CenterPoint's sparse CNN (`ghostpoint
//! distill`, the paper's "Architectural transferability" table; issue 14):
//!
//! 1. the teacher (its pretraining run's EMA network: encoder + Softmap and offset heads, eval mode,
//!    no gradient) encodes the full view: V^o at its loss cells (0.2 m), softmap logits, offsets;
//! 2. PointINS' pseudo-instances and offset targets on V^o, from the teacher alone;
//! 3. the CNN student encodes the *visible* points of the same view (the teacher's block mask);
//! 4. each visible point takes the hypercolumn of its CNN voxel — the features of `x_conv1` …
//!    `x_conv4` and of the encoded tensor at the cells containing that voxel, zero where a level has
//!    no active cell there — and a loss cell's student feature is the mean over its visible points
//!    ([`Hypercolumns`]): the matching rule between the CNN's anisotropic, strided grids and the
//!    teacher's 0.2 m cells;
//! 5. the student's own Softmap and offset heads read those features on V^vis, and the terms are
//!    pretraining's encoder-level ones: L = L_sem,vis + λ L_geo,vis (Zipf-Sinkhorn targets of the
//!    teacher's softmaps, offsets against the pseudo-instance targets).
//!
//! The paper specifies only that a frozen GhostPoint PTv3 teacher is distilled into the CNN "as
//! DOS does"; steps 3–5 (the student seeing the masked view without mask tokens, the hypercolumn
//! matching, fresh student heads of the teacher's sizes, the encoder-level terms only) are our
//! assumptions, listed in docs/ARCHITECTURE.md. The predictor-level terms (`distill.predictor`) are
//! not built.
use crate::data::scan::POINT_FEATS;
use crate::error::{Error, Result};
use crate::geom::hash::FxHashMap;
use crate::geom::voxel::key_b;
use crate::nn::spunet::{SpUnet, SpUnetConfig, SpUnetOutput, SparseTensor};
pub use crate::records::distill::DistillStats;
use crate::ssl::config::{Method, SslConfig};
use crate::ssl::heads::{OffsetHead, SoftmapHead};
use crate::ssl::model::SslNet;
use crate::ssl::objective::encoder::{discover_instances, encode_teacher_mode, geo_vis, sem_vis, TeacherOut};
use crate::ssl::objective::join::VisJoin;
use crate::ssl::objective::{LossGrid, ViewInput};
use crate::util::progress::timed;
use crate::util::rng::Rng;
use tch::{nn, Kind, Tensor};

/// The CNN student: the backbone under `cnn.*` (OpenPCDet names below it) and its heads.
pub struct CnnStudent {
    pub cnn: SpUnet,
    pub sem: SoftmapHead,
    pub off: OffsetHead,
    /// Hypercolumn width: Σ channels of conv1 … conv4 + conv_out.
    pub channels: i64,
}

impl CnnStudent {
    /// Heads of the teacher's sizes (`ssl.head_hidden`, `head_embed`, `prototypes`, `offset_hidden`).
    pub fn new(p: &nn::Path, cnn: &SpUnetConfig, ssl: &SslConfig) -> Result<CnnStudent> {
        if cnn.in_channels != POINT_FEATS as i64 {
            return Err(Error::config(
                "student.in_channels",
                format!("{}; our points carry {POINT_FEATS} features [x, y, z, intensity/255, Δt]", cnn.in_channels),
            ));
        }
        let channels = cnn.channels.iter().sum::<i64>() + cnn.channels[3];
        Ok(CnnStudent {
            cnn: SpUnet::new(&(p / "cnn"), cnn)?,
            sem: SoftmapHead::new(&(p / "sem"), channels, ssl.head_hidden as i64, ssl.head_embed as i64, ssl.prototypes as i64),
            off: OffsetHead::new(&(p / "off"), channels, ssl.offset_hidden as i64),
            channels,
        })
    }
}

/// Each visible point's CNN voxel and loss cell, and the student's loss cells V^vis.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypercolumns {
    /// Per kept point (inside the CNN's range): its voxel row and its loss-cell row.
    pub voxel_of_point: Vec<i64>,
    pub cell_of_point: Vec<i64>,
    /// Loss-cell keys of V^vis (the teacher's key encoding, [`key_b`] of `grid >> level`), in order
    /// of first appearance; only cells with a point inside the CNN's range.
    pub keys: Vec<i64>,
    /// The CNN input: `[M][C]` mean-VFE features, `(b, z, y, x)` cells.
    pub voxel_feat: Vec<f32>,
    pub voxel_cells: Vec<[i64; 4]>,
}

impl Hypercolumns {
    /// The visible points of `views` voxelized on the CNN's grid (in view order, first appearance),
    /// with the bookkeeping that maps CNN voxels to the teacher's loss cells (`g`'s stride).
    pub fn of_views(views: &[ViewInput], cnn: &SpUnetConfig, g: LossGrid) -> Result<Hypercolumns> {
        let level = g.stride.trailing_zeros();
        let mut h =
            Hypercolumns { voxel_of_point: vec![], cell_of_point: vec![], keys: vec![], voxel_feat: vec![], voxel_cells: vec![] };
        let mut cell_row: FxHashMap<i64, i64> = FxHashMap::default();
        for (b, v) in views.iter().enumerate() {
            let pts: Vec<usize> = (0..v.points.len()).filter(|&i| v.visible[i]).collect();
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
                    next
                });
                h.voxel_of_point.push(row);
                h.cell_of_point.push(cell);
            }
        }
        if h.keys.is_empty() {
            return Err(Error::data("distillation batch", "no visible point lies in student.point_cloud_range"));
        }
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

/// The teacher's frozen outputs on the full views (eval mode, no gradient).
pub fn teacher_targets(teacher: &SslNet, views: &[ViewInput], dev: tch::Device, rng: &Rng) -> Result<TeacherOut> {
    let (tb, _) = crate::ssl::objective::batches(views, dev)?;
    encode_teacher_mode(teacher, &tb, views, teacher.grid, rng, false)
}

/// One distillation step's loss: L_sem,vis + λ L_geo,vis of the CNN student against the frozen
/// teacher on the same views (the geometric term only for PointINS / GhostPoint teachers, whose
/// offset heads were trained).
pub fn distill_loss(
    student: &CnnStudent,
    teacher: &SslNet,
    ssl: &SslConfig,
    views: &[ViewInput],
    rng: &mut Rng,
) -> Result<(Tensor, DistillStats)> {
    let dev = student.sem_device();
    let grid = teacher.grid;
    let mut st = DistillStats::default();
    let t0 = timed("teacher");
    let t = teacher_targets(teacher, views, dev, rng)?;
    st.teacher_ms = t0.ms();
    let t0 = timed("student");
    let h = Hypercolumns::of_views(views, &student.cnn.cfg, grid)?;
    let f = student_features(student, &h, dev)?;
    st.student_ms = t0.ms();
    let join = VisJoin::new(&t.keys, &h.keys)?;
    let z = student.sem.forward(&f);
    let (sem, err) = sem_vis(&t.z, &z, &join, ssl);
    st.sinkhorn_err = err;
    (st.n_o, st.n_vis) = (t.keys.len(), h.keys.len());
    let mut loss = sem.shallow_clone();
    st.sem_vis = sem.double_value(&[]);
    if ssl.method != Method::Dos {
        let inst = discover_instances(&t, views.len(), ssl, grid, rng);
        st.n_instances = inst.views.iter().map(|v| v.instances.len()).sum();
        let (geo, _) = geo_vis(&student.off.forward(&f), &join, &inst);
        st.geo_vis = geo.double_value(&[]);
        loss = loss + geo * ssl.lambda();
    }
    st.total = loss.double_value(&[]);
    Ok((loss, st))
}

/// The student's features on its loss cells V^vis `[n_vis, Σ C]`.
pub fn student_features(student: &CnnStudent, h: &Hypercolumns, dev: tch::Device) -> Result<Tensor> {
    let m = h.voxel_cells.len() as i64;
    let feat = Tensor::from_slice(&h.voxel_feat).view([m, POINT_FEATS as i64]).to_device(dev);
    let cells: Vec<i64> = h.voxel_cells.iter().flatten().copied().collect();
    let cells = Tensor::from_slice(&cells).view([m, 4]).to_device(dev);
    let out = student.cnn.forward(&feat, &cells.select(1, 0), &cells.narrow(1, 1, 3), true)?;
    h.pool(&out, dev)
}

impl CnnStudent {
    fn sem_device(&self) -> tch::Device {
        self.cnn.conv_input.conv.weight.device()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::ptv3::config::Ptv3Mode;
    use crate::nn::ptv3::{PointBatch, Ptv3Config};
    use tch::Device;

    /// The tiny CNN grid (0.1 × 0.1 × 0.2 m over ±51.2 m × [−5, 3]: 1024 × 1024 × 41).
    fn cnn() -> SpUnetConfig {
        SpUnetConfig {
            voxel_size: [0.1, 0.1, 0.2],
            point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0],
            ..Default::default()
        }
    }

    /// `n` grid-sampled points in a 3 m × 2 m × 1.5 m block at (10, −5, 0), with input cells
    /// floor(p / 0.05) − origin (origin (−1200, −1200, −200), so they are ≥ 0 as a view's are);
    /// every third point masked.
    fn view(n: usize, seed: u64) -> ViewInput {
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
        ViewInput { points, grid, origin: [-1200, -1200, -200], visible, transform: Default::default(), boxes: vec![] }
    }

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
        let student = CnnStudent::new(&vs.root(), &cnn(), &SslConfig::default()).unwrap();
        let v = view(1500, 1);
        let h = Hypercolumns::of_views(std::slice::from_ref(&v), &cnn(), LossGrid { voxel: 0.05, stride: 4 }).unwrap();
        let m = h.voxel_cells.len() as i64;
        let feat = Tensor::from_slice(&h.voxel_feat).view([m, 5]);
        let cells: Vec<i64> = h.voxel_cells.iter().flatten().copied().collect();
        let cells = Tensor::from_slice(&cells).view([m, 4]);
        let out = tch::no_grad(|| student.cnn.forward(&feat, &cells.select(1, 0), &cells.narrow(1, 1, 3), false)).unwrap();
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

    /// The student's loss cells use the teacher's keys: with every point visible they are exactly
    /// the up-cast cells PTv3 computes; with the mask, a subset; each cell's pooled feature is the
    /// mean of its points' voxel hypercolumns.
    #[test]
    fn student_cells_are_the_teachers_up_cast_cells() {
        let mut v = view(1200, 2);
        let g = LossGrid { voxel: 0.05, stride: 4 };
        let masked = Hypercolumns::of_views(std::slice::from_ref(&v), &cnn(), g).unwrap();
        v.visible = vec![true; v.points.len()];
        let all = Hypercolumns::of_views(std::slice::from_ref(&v), &cnn(), g).unwrap();
        let model = Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 2 });
        let vs = nn::VarStore::new(Device::Cpu);
        let enc = crate::nn::ptv3::Ptv3::new(&vs.root(), &model).unwrap();
        let pb = PointBatch::from_parts(&v.points, &v.grid, &[v.points.len()], Device::Cpu).unwrap();
        let up = tch::no_grad(|| enc.forward(&pb, &mut Rng::new(0), false)).unwrap().upcast.unwrap();
        let mut t: Vec<i64> = crate::ssl::objective::vec_i64(&up.key);
        t.sort();
        let mut s = all.keys.clone();
        s.sort();
        assert_eq!(s, t, "all points visible: the same cells as the teacher");
        assert!(masked.keys.len() < all.keys.len() && masked.keys.iter().all(|k| t.binary_search(k).is_ok()));
        assert_eq!(masked.voxel_of_point.len(), v.points.len() - v.points.len().div_ceil(3), "every visible point is in range");

        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let student = CnnStudent::new(&vs.root(), &cnn(), &SslConfig::default()).unwrap();
        let f = tch::no_grad(|| student_features(&student, &masked, Device::Cpu)).unwrap();
        assert_eq!(f.size(), vec![masked.keys.len() as i64, 16 + 32 + 64 + 128 + 128]);
        // Cell 0 by hand: the mean of the first conv1 voxel columns of its points.
        let rows: Vec<i64> =
            (0..masked.cell_of_point.len()).filter(|&i| masked.cell_of_point[i] == 0).map(|i| masked.voxel_of_point[i]).collect();
        let conv1 = {
            let m = masked.voxel_cells.len() as i64;
            let feat = Tensor::from_slice(&masked.voxel_feat).view([m, 5]);
            let cells: Vec<i64> = masked.voxel_cells.iter().flatten().copied().collect();
            let cells = Tensor::from_slice(&cells).view([m, 4]);
            tch::no_grad(|| student.cnn.forward(&feat, &cells.select(1, 0), &cells.narrow(1, 1, 3), true)).unwrap().x_conv[0]
                .feat
                .shallow_clone()
        };
        let want = conv1.index_select(0, &Tensor::from_slice(&rows)).mean_dim([0].as_slice(), false, Kind::Float);
        let got = f.get(0).narrow(0, 0, 16);
        assert!((got - want).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn the_loss_is_sem_plus_lambda_geo_and_reaches_only_the_student() {
        let ssl = SslConfig { prototypes: 32, head_hidden: 64, head_embed: 16, offset_hidden: 32, ..Default::default() };
        let model = Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 2 });
        tch::manual_seed(1);
        let vs_t = nn::VarStore::new(Device::Cpu);
        let teacher = SslNet::new(&vs_t.root(), &model, &ssl, 0.0).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let student = CnnStudent::new(&vs.root(), &cnn(), &ssl).unwrap();
        let views = [view(1500, 3), view(1500, 4)];
        let (loss, st) = distill_loss(&student, &teacher, &ssl, &views, &mut Rng::new(0)).unwrap();
        assert!((st.total - (st.sem_vis + ssl.lambda() * st.geo_vis)).abs() < 1e-5, "{st:?}");
        assert!(st.sem_vis > 0.0 && st.n_vis < st.n_o && st.n_vis > 0, "{st:?}");
        loss.backward();
        let graded = |vs: &nn::VarStore, p: &str| {
            vs.variables()
                .into_iter()
                .filter(|(n, t)| {
                    n.starts_with(p) && t.grad().defined() && t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0
                })
                .count()
        };
        assert!(graded(&vs, "cnn.") > 50 && graded(&vs, "sem.") > 0, "the student learns");
        assert_eq!(graded(&vs_t, ""), 0, "the frozen teacher gets no gradient");
        let err = Hypercolumns::of_views(&[ViewInput { visible: vec![false; 1500], ..view(1500, 5) }], &cnn(), teacher.grid)
            .unwrap_err();
        assert!(err.to_string().contains("student.point_cloud_range"), "{err}");
    }
}
