//! One self-supervised training step (spec §6.3), for DOS, PointINS and GhostPoint alike:
//! teacher on the full views, student on the block-masked views, Softmap distillation on V^vis,
//! then (after the first warm-up stage) PIT/clustered offsets on V^vis and GhostPoint's
//! predictor-level distillation on the sampled neighbourhoods Q \ Q_vis.
use crate::error::{Error, Result};
use crate::geom::fit::fit_box;
use crate::geom::knn::knn_idw;
use crate::nn::ptv3::{PointBatch, Upcast};
use crate::ssl::config::{Method, PredictorSemLoss, SslConfig, TokenInit, UnobsOffsetTarget, Variant};
use crate::ssl::ground::ground_points;
use crate::ssl::instances::discover;
use crate::ssl::losses::{box_loss, box_target, offset_loss};
use crate::ssl::model::{interpolate, SslNet};
use crate::ssl::neighbourhood::{sample_neighbourhood, QKind};
use crate::ssl::pit::pit_offsets;
use crate::ssl::schedules::Phase;
use crate::ssl::softmap::{log_softmap, row_kl, softmap_kl, zipf_sinkhorn};
use crate::util::rng::Rng;
use std::collections::HashMap;
use std::time::Instant;
use tch::{Kind, Tensor};

/// Grid size of the input (m) and the loss-level stride.
pub const GRID: f32 = 0.05;
pub const LOSS_STRIDE: i32 = 4;

/// One augmented, grid-sampled view with its student mask.
#[derive(Debug, Clone)]
pub struct ViewInput {
    pub points: Vec<[f32; 5]>,
    /// 0.05 m grid coordinates (grid-sample minimum subtracted).
    pub grid: Vec<[i32; 3]>,
    /// The subtracted minimum: metric = (grid + origin) · 0.05.
    pub origin: [i64; 3],
    /// Student keeps the point.
    pub visible: Vec<bool>,
    /// Ground-truth boxes in the view frame, when the source has them (only for measuring
    /// hallucination quality; never used by the losses).
    pub boxes: Vec<crate::geom::boxes::Box3d>,
}

/// The four terms of Eq. total, and the optional box term (zero tensors where a term is off).
pub struct LossParts {
    pub sem_vis: Tensor,
    pub geo_vis: Tensor,
    pub sem_nvis: Tensor,
    pub geo_nvis: Tensor,
    pub lambda: f64,
    /// "+Box regression" term and its weight λ_box (0 when off).
    pub box_reg: Tensor,
    pub box_weight: f64,
}

impl LossParts {
    /// L = L_sem,vis + λ L_geo,vis + L_sem,¬vis + λ L_geo,¬vis (+ λ_box L_box).
    pub fn total(&self) -> Tensor {
        &self.sem_vis
            + &self.geo_vis * self.lambda
            + &self.sem_nvis
            + &self.geo_nvis * self.lambda
            + &self.box_reg * self.box_weight
    }
}

/// Identity overwrite (paper §3.2): the predictor's outputs are kept only on Q \ Q_vis; visible
/// queries keep their encoder tokens. `encoder_vis` holds the Q_vis rows' encoder tokens in Q order.
pub fn overwrite_visible(encoder_vis: &Tensor, predicted: &Tensor, kind: &[QKind]) -> Tensor {
    merge_rows(&kind.iter().map(|k| *k == QKind::Vis).collect::<Vec<_>>(), encoder_vis, predicted, true)
}

/// Asymmetric teacher targets: encoder features (or what the heads made of them) on occupied
/// queries (Q ∩ V^o, rows of `encoder_occ` in Q order), the teacher predictor's hallucinations
/// on Q_unobs (rows of `predicted_unobs` in Q order).
pub fn teacher_targets(encoder_occ: &Tensor, predicted_unobs: &Tensor, kind: &[QKind]) -> Tensor {
    merge_rows(&kind.iter().map(|k| *k != QKind::Unobs).collect::<Vec<_>>(), encoder_occ, predicted_unobs, false)
}

/// Rows where `take_a` holds come from `a` in order, the others from `b` (in order, or, with
/// `b_full`, `b` has every row and only the others are read).
fn merge_rows(take_a: &[bool], a: &Tensor, b: &Tensor, b_full: bool) -> Tensor {
    let n_a = take_a.iter().filter(|x| **x).count() as i64;
    let mut pos = Vec::with_capacity(take_a.len());
    let (mut ia, mut ib) = (0i64, 0i64);
    for (i, &t) in take_a.iter().enumerate() {
        if t {
            pos.push(ia);
            ia += 1;
        } else {
            pos.push(n_a + if b_full { i as i64 } else { ib });
            ib += 1;
        }
    }
    let both = Tensor::cat(&[a, b], 0);
    both.index_select(0, &Tensor::from_slice(&pos).to_device(a.device()))
}

/// IDW k-NN weights for the queries `rows` of Q (ascending), each from the sources of its own view:
/// `src_batch`/`src_xyz` the source voxels' view and centre. Returns global source rows and weights,
/// `rows.len() × k` row-major.
fn knn_rows(
    src_batch: &[i64],
    src_xyz: &[[f32; 3]],
    q_view: &[usize],
    q_centres: &[[f32; 3]],
    rows: &[usize],
    k: usize,
) -> (Vec<u32>, Vec<f32>) {
    let (mut idx, mut w) = (Vec::with_capacity(rows.len() * k), Vec::with_capacity(rows.len() * k));
    let mut start = 0;
    while start < rows.len() {
        let view = q_view[rows[start]];
        let end = start + rows[start..].iter().take_while(|&&i| q_view[i] == view).count();
        let src: Vec<usize> = (0..src_batch.len()).filter(|&i| src_batch[i] == view as i64).collect();
        let pts: Vec<[f32; 3]> = src.iter().map(|&i| src_xyz[i]).collect();
        let qs: Vec<[f32; 3]> = rows[start..end].iter().map(|&i| q_centres[i]).collect();
        let (si, sw) = knn_idw(&pts, &qs, k);
        idx.extend(si.iter().map(|&j| src.get(j as usize).copied().unwrap_or(0) as u32));
        w.extend(sw);
        start = end;
    }
    (idx, w)
}

/// The losses and counters of a step.
#[derive(Debug, Default)]
pub struct StepStats {
    pub sem_vis: f64,
    pub geo_vis: f64,
    pub sem_nvis: f64,
    pub geo_nvis: f64,
    /// "+Box regression" loss (0 when off) and the boxes fitted to pseudo-instances.
    pub box_reg: f64,
    pub n_boxes: usize,
    pub q_vis: usize,
    pub q_mask: usize,
    pub q_unobs: usize,
    pub n_instances: usize,
    pub sinkhorn_err: f64,
    pub t_teacher: f64,
    pub t_student: f64,
    pub t_cluster: f64,
    pub t_sample: f64,
    pub t_predictor: f64,
    /// Measuring hallucination quality (diagnostic; zero without ground-truth boxes).
    pub t_quality: f64,
    /// Hallucination quality against ground-truth boxes (None without boxes or without Q_unobs).
    pub quality: Option<Quality>,
    /// Internals of the step for `--dump-every` (filled when requested).
    pub dump: Vec<(String, Tensor)>,
}

/// What the paper can only show in pictures (Fig. 1), measured against ground-truth boxes.
#[derive(Debug, Clone, Default)]
pub struct Quality {
    /// Fraction of the sampled unobserved voxels (Q_unobs) whose centre lies in a ground-truth box.
    pub unobs_in_box: f64,
    /// Ground-truth objects compared (≥ 5 points and a pseudo-instance overlapping the box).
    pub objects: usize,
    /// Mean BEV distance (m) from the centroid of an object's points to its box centre.
    pub visible_centroid_err: f64,
    /// Mean BEV distance (m) from the centroid of the overlapping pseudo-instance plus its
    /// hallucinated (Q_unobs) voxels to the box centre.
    pub halluc_centroid_err: f64,
}

fn t_i64(v: &[i64], dev: tch::Device) -> Tensor {
    Tensor::from_slice(v).to_device(dev)
}

fn rows3(t: &Tensor) -> Vec<[f32; 3]> {
    let v: Vec<f32> =
        Vec::try_from(&t.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous().view([-1])).unwrap_or_default();
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn rows3_i64(t: &Tensor) -> Vec<[i64; 3]> {
    let v: Vec<i64> = Vec::try_from(&t.to_device(tch::Device::Cpu).contiguous().view([-1])).unwrap_or_default();
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn vec_i64(t: &Tensor) -> Vec<i64> {
    Vec::try_from(&t.to_device(tch::Device::Cpu).contiguous().view([-1])).unwrap_or_default()
}

/// Build the teacher (full) and student (visible) batches of the views.
pub fn batches(views: &[ViewInput], dev: tch::Device) -> Result<(PointBatch, PointBatch)> {
    let (mut tp, mut tg, mut to) = (Vec::new(), Vec::new(), Vec::new());
    let (mut sp, mut sg, mut so) = (Vec::new(), Vec::new(), Vec::new());
    for v in views {
        tp.extend_from_slice(&v.points);
        tg.extend_from_slice(&v.grid);
        to.push(tp.len());
        for ((p, g), &vis) in v.points.iter().zip(&v.grid).zip(&v.visible) {
            if vis {
                sp.push(*p);
                sg.push(*g);
            }
        }
        if so.last().copied().unwrap_or(0) == sp.len() {
            return Err(Error::data(
                "pretraining batch",
                "a view has no visible points after masking (scan too small for the mask ratio)",
            ));
        }
        so.push(sp.len());
    }
    Ok((PointBatch::from_parts(&tp, &tg, &to, dev)?, PointBatch::from_parts(&sp, &sg, &so, dev)?))
}

/// The full loss of one step. `phase` decides which terms are on; `rng` is the step's generator;
/// with `dump`, the step's internals are returned in `StepStats::dump`.
pub fn ssl_loss(
    student: &SslNet,
    teacher: &SslNet,
    cfg: &SslConfig,
    views: &[ViewInput],
    phase: Phase,
    rng: &mut Rng,
    dump: bool,
) -> Result<(Tensor, StepStats)> {
    let (parts, st) = ssl_loss_parts(student, teacher, cfg, views, phase, rng, dump)?;
    Ok((parts.total(), st))
}

/// The four terms separately (for tests and diagnostics); `dump` fills `StepStats::dump`.
pub fn ssl_loss_parts(
    student: &SslNet,
    teacher: &SslNet,
    cfg: &SslConfig,
    views: &[ViewInput],
    phase: Phase,
    rng: &mut Rng,
    dump: bool,
) -> Result<(LossParts, StepStats)> {
    let dev = student.encoder.device;
    let mut st = StepStats::default();
    let zero = || Tensor::zeros([], (Kind::Float, dev));
    let lambda = cfg.lambda();
    let (tb, sb) = batches(views, dev)?;
    // 3. Teacher encoder on the full views (no gradient; batch statistics like the student).
    let t0 = Instant::now();
    let (tu, zt, ot) = tch::no_grad(|| -> Result<(Upcast, Tensor, Tensor)> {
        let out = teacher.encoder.forward(&tb, &mut rng.clone(), true)?;
        let u = out.upcast.ok_or_else(|| Error::runtime("teacher encoder has no up-cast output"))?;
        let z = teacher.sem.forward(&u.feat);
        let o = teacher.off.forward(&u.feat);
        Ok((u, z, o))
    })?;
    st.t_teacher = t0.elapsed().as_secs_f64();
    // 4. Student encoder on the visible points.
    let t0 = Instant::now();
    let out = student.encoder.forward(&sb, rng, true)?;
    let su = out.upcast.ok_or_else(|| Error::runtime("student encoder has no up-cast output"))?;
    let f = su.feat.shallow_clone(); // [N_vis, C]
    let z = student.sem.forward(&f);
    st.t_student = t0.elapsed().as_secs_f64();
    // Join V^vis ⊆ V^o by cell key.
    let tkeys = vec_i64(&tu.key);
    let skeys = vec_i64(&su.key);
    let trow: HashMap<i64, usize> = tkeys.iter().enumerate().map(|(i, &k)| (k, i)).collect();
    let vis_to_o: Vec<i64> = skeys
        .iter()
        .map(|k| {
            trow.get(k).map(|&i| i as i64).ok_or_else(|| {
                Error::runtime("a student voxel is not among the teacher's (V^vis ⊄ V^o): the views' grids differ")
            })
        })
        .collect::<Result<_>>()?;
    let o_to_vis: HashMap<usize, usize> = vis_to_o.iter().enumerate().map(|(s, &t)| (t as usize, s)).collect();
    let vis_idx = t_i64(&vis_to_o, dev);
    // 5. L_sem,vis: Zipf-Sinkhorn target on the teacher's V^vis rows.
    let sk = zipf_sinkhorn(&zt.index_select(0, &vis_idx), cfg.tau_teacher, cfg.zipf_alpha, cfg.sinkhorn_iters);
    st.sinkhorn_err = sk.row_err;
    let l_sem_vis = softmap_kl(&sk.log_target, &log_softmap(&z, cfg.tau_student));
    st.sem_vis = l_sem_vis.double_value(&[]);
    if phase == Phase::SoftmapOnly || cfg.method == Method::Dos {
        return Ok((
            LossParts {
                sem_vis: l_sem_vis,
                geo_vis: zero(),
                sem_nvis: zero(),
                geo_nvis: zero(),
                lambda,
                box_reg: zero(),
                box_weight: 0.0,
            },
            st,
        ));
    }
    let detach = phase == Phase::Detached;
    let f_b = if detach { f.detach() } else { f.shallow_clone() };
    let o_s = student.off.forward(&f_b);
    // 6–7. Per view: ground removal, PIT, clustering → instances and offset targets on V^o.
    let t0 = Instant::now();
    let t_batch = vec_i64(&tu.batch);
    let t_xyz = rows3(&tu.coord);
    let t_off = rows3(&ot);
    let t_grid = rows3_i64(&tu.grid);
    let n_o = t_batch.len();
    let mut target = vec![[0f32; 3]; n_o];
    let mut has_target = vec![false; n_o];
    let mut per_view: Vec<(Vec<usize>, Vec<Vec<usize>>)> = Vec::with_capacity(views.len());
    let mut box_tgt: Vec<Option<[f32; 8]>> = vec![None; if cfg.box_regression.is_some() { n_o } else { 0 }];
    for b in 0..views.len() {
        let rows: Vec<usize> = (0..n_o).filter(|&i| t_batch[i] == b as i64).collect();
        let xyz: Vec<[f32; 3]> = rows.iter().map(|&i| t_xyz[i]).collect();
        let ground = ground_points(&xyz, &cfg.ground);
        let offs: Vec<[f32; 3]> = rows.iter().map(|&i| t_off[i]).collect();
        let feats = tu.feat.index_select(0, &t_i64(&rows.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev));
        let d = discover(&xyz, &feats, &offs, &ground, &cfg.cluster, cfg.pit_mu, cfg.pit_sigma, rng);
        if cfg.box_regression.is_some() {
            // One box per pseudo-instance, fitted to its teacher voxel centres (+ one loss voxel).
            for ins in &d.instances {
                let pts: Vec<[f64; 3]> = ins.iter().map(|&j| xyz[j].map(|v| v as f64)).collect();
                if let Some(bx) = fit_box(&pts, (GRID * LOSS_STRIDE as f32) as f64) {
                    st.n_boxes += 1;
                    for &j in ins {
                        box_tgt[rows[j]] = Some(box_target(&bx, xyz[j]));
                    }
                }
            }
        }
        for (j, &i) in rows.iter().enumerate() {
            target[i] = d.target[j];
            has_target[i] = d.has_target[j];
        }
        st.n_instances += d.instances.len();
        per_view.push((rows, d.instances));
    }
    st.t_cluster = t0.elapsed().as_secs_f64();
    // 8. L_geo,vis over non-ground visible voxels.
    let sel: Vec<i64> = (0..vis_to_o.len()).filter(|&s| has_target[vis_to_o[s] as usize]).map(|s| s as i64).collect();
    let tgt: Vec<f32> = sel.iter().flat_map(|&s| target[vis_to_o[s as usize] as usize]).collect();
    let l_geo_vis = if sel.is_empty() {
        Tensor::zeros([], (Kind::Float, dev))
    } else {
        offset_loss(&o_s.index_select(0, &t_i64(&sel, dev)), &Tensor::from_slice(&tgt).to_device(dev).view([-1, 3]))
    };
    st.geo_vis = l_geo_vis.double_value(&[]);
    // "+Box regression": the student's visible voxels of fitted pseudo-instances.
    let (l_box, box_weight) = match (&cfg.box_regression, &student.boxes) {
        (Some(bc), Some(head)) => {
            let bsel: Vec<i64> =
                (0..vis_to_o.len()).filter(|&s| box_tgt[vis_to_o[s] as usize].is_some()).map(|s| s as i64).collect();
            let l = if bsel.is_empty() {
                zero()
            } else {
                let bt: Vec<f32> =
                    bsel.iter().flat_map(|&s| box_tgt[vis_to_o[s as usize] as usize].unwrap_or_default()).collect();
                box_loss(
                    &head.forward(&f_b.index_select(0, &t_i64(&bsel, dev))),
                    &Tensor::from_slice(&bt).to_device(dev).view([-1, 8]),
                    bc.beta,
                )
            };
            (l, bc.weight)
        }
        _ => (zero(), 0.0),
    };
    st.box_reg = l_box.double_value(&[]);
    let early = |st: StepStats, sem_vis: Tensor, geo_vis: Tensor| {
        Ok((
            LossParts {
                sem_vis,
                geo_vis,
                sem_nvis: zero(),
                geo_nvis: zero(),
                lambda,
                box_reg: l_box.shallow_clone(),
                box_weight,
            },
            st,
        ))
    };
    if cfg.method != Method::Ghostpoint {
        return early(st, l_sem_vis, l_geo_vis);
    }
    // 9–10. Neighbourhood sampling per view.
    let t0 = Instant::now();
    struct Q {
        cells: Vec<[i32; 3]>,
        centres: Vec<[f32; 3]>,
        kind: Vec<QKind>,
        /// teacher row for occupied cells
        occ: Vec<i64>,
        offsets: Vec<usize>,
        view: Vec<usize>,
    }
    let mut q = Q { cells: vec![], centres: vec![], kind: vec![], occ: vec![], offsets: vec![], view: vec![] };
    for (b, (rows, instances)) in per_view.iter().enumerate() {
        let cells: Vec<[i32; 3]> =
            rows.iter().map(|&i| [t_grid[i][0] as i32, t_grid[i][1] as i32, t_grid[i][2] as i32]).collect();
        let visible: Vec<bool> = rows.iter().map(|i| o_to_vis.contains_key(i)).collect();
        let n = sample_neighbourhood(&cells, &visible, instances, &cfg.neighbourhood, rng);
        if n.cells.is_empty() {
            continue;
        }
        let o = views[b].origin;
        for (k, c) in n.cells.iter().enumerate() {
            q.cells.push(*c);
            q.kind.push(n.kind[k]);
            q.view.push(b);
            match n.kind[k] {
                QKind::Unobs => {
                    q.occ.push(-1);
                    let s = LOSS_STRIDE as i64;
                    q.centres.push([
                        ((c[0] as i64 * s + s / 2 + o[0]) as f32) * GRID,
                        ((c[1] as i64 * s + s / 2 + o[1]) as f32) * GRID,
                        ((c[2] as i64 * s + s / 2 + o[2]) as f32) * GRID,
                    ]);
                }
                _ => {
                    let r = rows[n.occ[k] as usize];
                    q.occ.push(r as i64);
                    q.centres.push(t_xyz[r]);
                }
            }
        }
        q.offsets.push(q.cells.len());
    }
    st.q_vis = q.kind.iter().filter(|k| **k == QKind::Vis).count();
    st.q_mask = q.kind.iter().filter(|k| **k == QKind::Mask).count();
    st.q_unobs = q.kind.iter().filter(|k| **k == QKind::Unobs).count();
    if q.cells.is_empty() || st.q_mask + st.q_unobs == 0 {
        st.t_sample = t0.elapsed().as_secs_f64();
        return early(st, l_sem_vis, l_geo_vis);
    }
    // 11. Tokens: encoder features on Q_vis, k-NN interpolation (or the mask token) elsewhere. With a
    // predictor they are built in its input width: its input projection is affine and the IDW weights
    // sum to 1, so projecting the encoder rows first and interpolating the projections equals
    // projecting the interpolated features, with gathers C_G instead of C wide. Only the queries that
    // use a k-NN search it (student, from V^vis: Q \ Q_vis; teacher, from V^o: Q_unobs).
    let s_batch = vec_i64(&su.batch);
    let s_xyz = rows3(&su.coord);
    let f_tok = if detach { f.detach() } else { f.shallow_clone() };
    let k = match cfg.token_init {
        TokenInit::Knn { k } => k,
        TokenInit::MaskToken => 1,
    };
    let m_total = q.cells.len();
    let vis_q: Vec<usize> = (0..m_total).filter(|&i| q.kind[i] == QKind::Vis).collect();
    let nvis_q: Vec<usize> = (0..m_total).filter(|&i| q.kind[i] != QKind::Vis).collect();
    let unobs_q: Vec<usize> = (0..m_total).filter(|&i| q.kind[i] == QKind::Unobs).collect();
    let s_vis_rows = t_i64(&vis_q.iter().map(|&i| o_to_vis[&(q.occ[i] as usize)] as i64).collect::<Vec<_>>(), dev);
    let s_src = match &student.predictor {
        Some(p) => p.proj_in.forward(&f_tok),
        None => f_tok.shallow_clone(),
    };
    let s_init = match student.predictor.as_ref().and_then(|p| p.mask_embedding()) {
        Some(m) => m.expand([nvis_q.len() as i64, -1], false),
        None => {
            let (si, sw) = knn_rows(&s_batch, &s_xyz, &q.view, &q.centres, &nvis_q, k);
            interpolate(&s_src, &si, &sw, k)
        }
    };
    let is_vis: Vec<bool> = q.kind.iter().map(|x| *x == QKind::Vis).collect();
    let x0 = merge_rows(&is_vis, &s_src.index_select(0, &s_vis_rows), &s_init, false); // [M, C_G or C]
    st.t_sample = t0.elapsed().as_secs_f64();
    // 12. Student predictor, identity overwrite on Q_vis.
    let t0 = Instant::now();
    let h = match &student.predictor {
        Some(p) => p.forward_embedded(&x0, &q.cells, &q.centres, &q.offsets, rng, true)?,
        None => x0,
    };
    let h = overwrite_visible(&f_tok.index_select(0, &s_vis_rows), &h, &q.kind);
    let t_rng = rng.clone();
    // The loss set: Q \ Q_vis, or Q_mask only (no hallucination), or |Q_mask| draws (swap).
    let loss_rows: Vec<usize> = match cfg.variant {
        Variant::NoHallucination => nvis_q.iter().copied().filter(|&i| q.kind[i] == QKind::Mask).collect(),
        Variant::Swap => {
            let mut p = nvis_q.clone();
            rng.shuffle(&mut p);
            p.truncate(st.q_mask);
            p.sort_unstable();
            p
        }
        _ => nvis_q.clone(),
    };
    if loss_rows.is_empty() {
        st.t_predictor = t0.elapsed().as_secs_f64();
        return early(st, l_sem_vis, l_geo_vis);
    }
    let lr_t = t_i64(&loss_rows.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev);
    let h_l = h.index_select(0, &lr_t);
    let pi = student.sem.forward(&h_l);
    let dg = student.off.forward(&h_l);
    // 13. Teacher targets on the loss set: the teacher heads' outputs on the encoder features
    // (zt, ot, already computed on V^o) for occupied queries, the teacher heads on the teacher
    // predictor's hallucinations for Q_unobs. The teacher predictor runs only when the loss set has
    // Q_unobs queries whose targets come from it (not with zero targets).
    let loss_kind: Vec<QKind> = loss_rows.iter().map(|&i| q.kind[i]).collect();
    // The third value keeps the teacher's hallucinations on all of Q_unobs (rows of unobs_q) for dumps.
    let (zt_q, ot_q, th_unobs_all) = tch::no_grad(|| -> Result<(Tensor, Tensor, Option<Tensor>)> {
        let occ_rows: Vec<i64> = loss_rows.iter().filter(|&&i| q.kind[i] != QKind::Unobs).map(|&i| q.occ[i]).collect();
        let occ_t = t_i64(&occ_rows, dev);
        let (z_occ, o_occ) = (zt.index_select(0, &occ_t), ot.index_select(0, &occ_t));
        let lu: Vec<usize> = loss_rows.iter().copied().filter(|&i| q.kind[i] == QKind::Unobs).collect();
        if lu.is_empty() {
            return Ok((z_occ, o_occ, None));
        }
        if cfg.variant == Variant::ZeroTargets {
            // Q_unobs targets are uniform Softmaps and zero offsets, set below; no hallucination needed.
            let zeros = |t: &Tensor| Tensor::zeros([lu.len() as i64, t.size()[1]], (Kind::Float, dev));
            return Ok((teacher_targets(&z_occ, &zeros(&zt), &loss_kind), teacher_targets(&o_occ, &zeros(&ot), &loss_kind), None));
        }
        let t_src = match &teacher.predictor {
            Some(p) => p.proj_in.forward(&tu.feat),
            None => tu.feat.shallow_clone(),
        };
        let t_init = match teacher.predictor.as_ref().and_then(|p| p.mask_embedding()) {
            Some(m) => m.expand([unobs_q.len() as i64, -1], false),
            None => {
                let (ti, tw) = knn_rows(&t_batch, &t_xyz, &q.view, &q.centres, &unobs_q, k);
                interpolate(&t_src, &ti, &tw, k)
            }
        };
        // Hallucinations on Q_unobs (rows of unobs_q), then those of the loss set.
        let th_unobs = match &teacher.predictor {
            Some(p) => {
                let occ_all =
                    t_i64(&(0..m_total).filter(|&i| q.kind[i] != QKind::Unobs).map(|i| q.occ[i]).collect::<Vec<_>>(), dev);
                let is_occ: Vec<bool> = q.kind.iter().map(|x| *x != QKind::Unobs).collect();
                let tx0 = merge_rows(&is_occ, &t_src.index_select(0, &occ_all), &t_init, false);
                let th = p.forward_embedded(&tx0, &q.cells, &q.centres, &q.offsets, &mut t_rng.clone(), true)?;
                th.index_select(0, &t_i64(&unobs_q.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev))
            }
            None => t_init,
        };
        // Positions of the loss set's Q_unobs queries among unobs_q (both ascending).
        let mut pos = Vec::with_capacity(lu.len());
        let mut it = unobs_q.iter().enumerate();
        for &i in &lu {
            pos.extend(it.by_ref().find(|(_, &u)| u == i).map(|(j, _)| j as i64));
        }
        let th_l = th_unobs.index_select(0, &t_i64(&pos, dev));
        Ok((
            teacher_targets(&z_occ, &teacher.sem.forward(&th_l), &loss_kind),
            teacher_targets(&o_occ, &teacher.off.forward(&th_l), &loss_kind),
            dump.then_some(th_unobs),
        ))
    })?;
    let unobs: Vec<bool> = loss_rows.iter().map(|&i| q.kind[i] == QKind::Unobs).collect();
    // Offset targets: δ̃ from clustering on Q_mask; the teacher predictor's offsets (PIT per view) on Q_unobs.
    let ot_rows = rows3(&ot_q);
    let mut g_tgt: Vec<[f32; 3]> = vec![[0.0; 3]; loss_rows.len()];
    let mut g_has: Vec<bool> = vec![true; loss_rows.len()];
    for (j, &i) in loss_rows.iter().enumerate() {
        if q.kind[i] == QKind::Mask {
            let r = q.occ[i] as usize;
            g_tgt[j] = target[r];
            g_has[j] = has_target[r];
        }
    }
    if cfg.variant != Variant::ZeroTargets {
        let mut by_view: HashMap<usize, Vec<usize>> = HashMap::new();
        for (j, &i) in loss_rows.iter().enumerate() {
            if unobs[j] {
                by_view.entry(q.view[i]).or_default().push(j);
            }
        }
        let mut views_sorted: Vec<_> = by_view.into_iter().collect();
        views_sorted.sort_by_key(|(v, _)| *v);
        for (_, js) in views_sorted {
            let raw: Vec<[f32; 3]> = js.iter().map(|&j| ot_rows[j]).collect();
            let t = match cfg.unobs_offset_target {
                UnobsOffsetTarget::Pit => pit_offsets(&raw, cfg.pit_mu, cfg.pit_sigma),
                UnobsOffsetTarget::Raw => raw,
            };
            for (k, &j) in js.iter().enumerate() {
                g_tgt[j] = t[k];
            }
        }
    }
    let gsel: Vec<i64> = (0..loss_rows.len()).filter(|&j| g_has[j]).map(|j| j as i64).collect();
    let l_geo_nvis = if gsel.is_empty() {
        Tensor::zeros([], (Kind::Float, dev))
    } else {
        let gt: Vec<f32> = gsel.iter().flat_map(|&j| g_tgt[j as usize]).collect();
        offset_loss(&dg.index_select(0, &t_i64(&gsel, dev)), &Tensor::from_slice(&gt).to_device(dev).view([-1, 3]))
    };
    // Semantic: Zipf-Sinkhorn over the loss set (column form) or per voxel (row form); zero targets
    // replace the Q_unobs targets by uniform distributions over prototypes.
    let l_sem_nvis = if cfg.variant == Variant::ZeroTargets {
        let occ: Vec<i64> = (0..loss_rows.len()).filter(|&j| !unobs[j]).map(|j| j as i64).collect();
        let un: Vec<i64> = (0..loss_rows.len()).filter(|&j| unobs[j]).map(|j| j as i64).collect();
        let mut l = Tensor::zeros([], (Kind::Float, dev));
        if !occ.is_empty() {
            let oi = t_i64(&occ, dev);
            let sk = zipf_sinkhorn(&zt_q.index_select(0, &oi), cfg.tau_teacher, cfg.zipf_alpha, cfg.sinkhorn_iters);
            l = l + softmap_kl(&sk.log_target, &log_softmap(&pi.index_select(0, &oi), cfg.tau_student))
                * (occ.len() as f64 / loss_rows.len() as f64);
        }
        if !un.is_empty() {
            let ui = t_i64(&un, dev);
            let kk = cfg.prototypes as i64;
            let uniform = Tensor::full([un.len() as i64, kk], -(kk as f64).ln(), (Kind::Float, dev));
            l = l + row_kl(&uniform, &pi.index_select(0, &ui), cfg.tau_student) * (un.len() as f64 / loss_rows.len() as f64);
        }
        l
    } else {
        let sk = zipf_sinkhorn(&zt_q, cfg.tau_teacher, cfg.zipf_alpha, cfg.sinkhorn_iters);
        match cfg.predictor_sem_loss {
            PredictorSemLoss::Column => softmap_kl(&sk.log_target, &log_softmap(&pi, cfg.tau_student)),
            PredictorSemLoss::Row => row_kl(&sk.log_target, &pi, cfg.tau_student),
        }
    };
    st.sem_nvis = l_sem_nvis.double_value(&[]);
    st.geo_nvis = l_geo_nvis.double_value(&[]);
    st.t_predictor = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    st.quality = measure_quality(views, &per_view, &t_xyz, &t_grid, &q.centres, &q.kind, &q.view, cfg.neighbourhood.ks);
    st.t_quality = t0.elapsed().as_secs_f64();
    if dump {
        let dg_all = tch::no_grad(|| student.off.forward(&h));
        // Teacher features on all of Q: encoder features on occupied queries, the teacher predictor's
        // hallucinations on Q_unobs (zeros where it did not run: no Q_unobs in the loss set, zero targets).
        let m_all = q.kind.len() as i64;
        let c_feat = tu.feat.size()[1];
        let occ_q: Vec<i64> = (0..q.kind.len()).filter(|&i| q.kind[i] != QKind::Unobs).map(|i| i as i64).collect();
        let occ_src: Vec<i64> = occ_q.iter().map(|&i| q.occ[i as usize]).collect();
        let mut t_h = Tensor::zeros([m_all, c_feat], (Kind::Float, dev));
        if !occ_q.is_empty() {
            t_h = t_h.index_copy(0, &t_i64(&occ_q, dev), &tu.feat.index_select(0, &t_i64(&occ_src, dev)).detach().to_kind(Kind::Float));
        }
        if let Some(th) = &th_unobs_all {
            // One row per entry of unobs_q, by construction.
            let uq: Vec<i64> = unobs_q.iter().map(|&i| i as i64).collect();
            t_h = t_h.index_copy(0, &t_i64(&uq, dev), &th.to_kind(Kind::Float));
        }
        for b in 0..views.len().min(2) {
            let (rows, instances) = &per_view[b];
            let mut inst = vec![-1i64; rows.len()];
            for (j, ins) in instances.iter().enumerate() {
                for &v in ins {
                    inst[v] = j as i64;
                }
            }
            let rows_t = t_i64(&rows.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev);
            let qrows: Vec<i64> = (0..q.view.len()).filter(|&i| q.view[i] == b).map(|i| i as i64).collect();
            let qr = t_i64(&qrows, dev);
            let v = &views[b];
            let pts: Vec<f32> = v.points.iter().flatten().copied().collect();
            let vis: Vec<u8> = v.visible.iter().map(|&x| x as u8).collect();
            let vvis: Vec<u8> = rows.iter().map(|i| o_to_vis.contains_key(i) as u8).collect();
            let kinds: Vec<u8> = qrows.iter().map(|&i| q.kind[i as usize] as u8).collect();
            let qc: Vec<f32> = qrows.iter().flat_map(|&i| q.centres[i as usize]).collect();
            let tgt: Vec<f32> = rows.iter().flat_map(|&i| target[i]).collect();
            let boxes: Vec<f32> = v
                .boxes
                .iter()
                .flat_map(|x| [x.center[0], x.center[1], x.center[2], x.size[0], x.size[1], x.size[2], x.yaw].map(|a| a as f32))
                .collect();
            let pre = format!("view{b}");
            st.dump.extend([
                (format!("{pre}/points"), Tensor::from_slice(&pts).view([-1, 5])),
                (format!("{pre}/visible"), Tensor::from_slice(&vis)),
                (format!("{pre}/voxel_xyz"), tu.coord.index_select(0, &rows_t).to_device(tch::Device::Cpu)),
                (format!("{pre}/voxel_visible"), Tensor::from_slice(&vvis)),
                (format!("{pre}/instance"), Tensor::from_slice(&inst)),
                (format!("{pre}/teacher_offset"), ot.index_select(0, &rows_t).to_device(tch::Device::Cpu)),
                (format!("{pre}/offset_target"), Tensor::from_slice(&tgt).view([-1, 3])),
                (format!("{pre}/teacher_feat"), tu.feat.index_select(0, &rows_t).to_device(tch::Device::Cpu)),
                (format!("{pre}/q_centres"), Tensor::from_slice(&qc).view([-1, 3])),
                (format!("{pre}/q_kind"), Tensor::from_slice(&kinds)),
                (format!("{pre}/q_pred_offset"), dg_all.index_select(0, &qr).to_device(tch::Device::Cpu)),
                // The teacher's targets on Q (encoder features on occupied, hallucinations on Q_unobs) and the
                // view's ground-truth boxes [cx, cy, cz, l, w, h, yaw] (for `ghostpoint viz dump`; never a loss input).
                (format!("{pre}/q_teacher_feat"), t_h.index_select(0, &qr).to_device(tch::Device::Cpu)),
                (format!("{pre}/boxes"), Tensor::from_slice(&boxes).view([-1, 7])),
            ]);
        }
    }
    // 14. Eq. total is LossParts::total.
    Ok((
        LossParts {
            sem_vis: l_sem_vis,
            geo_vis: l_geo_vis,
            sem_nvis: l_sem_nvis,
            geo_nvis: l_geo_nvis,
            lambda,
            box_reg: l_box,
            box_weight,
        },
        st,
    ))
}

/// Hallucination quality of one step (see [`Quality`]).
#[allow(clippy::too_many_arguments)]
fn measure_quality(
    views: &[ViewInput],
    per_view: &[(Vec<usize>, Vec<Vec<usize>>)],
    t_xyz: &[[f32; 3]],
    t_grid: &[[i64; 3]],
    q_centres: &[[f32; 3]],
    q_kind: &[QKind],
    q_view: &[usize],
    ks: usize,
) -> Option<Quality> {
    if views.iter().all(|v| v.boxes.is_empty()) {
        return None;
    }
    // Every containment test below is behind a bounding-sphere pre-filter (exact: a point in a box
    // is within its half-diagonal of the centre), and the dilation test behind the instance's cell
    // bounds, so the cost is no longer boxes × all points × ks³ lookups.
    let radius =
        |b: &crate::geom::boxes::Box3d| 0.5 * (b.size[0] * b.size[0] + b.size[1] * b.size[1] + b.size[2] * b.size[2]).sqrt();
    let near_box = |b: &crate::geom::boxes::Box3d, r: f64, p: [f64; 3]| {
        (p[0] - b.center[0]).abs() <= r && (p[1] - b.center[1]).abs() <= r && (p[2] - b.center[2]).abs() <= r && b.contains(p)
    };
    let radii: Vec<Vec<f64>> = views.iter().map(|v| v.boxes.iter().map(radius).collect()).collect();
    let (mut inside, mut unobs) = (0usize, 0usize);
    for (i, c) in q_centres.iter().enumerate() {
        if q_kind[i] == QKind::Unobs {
            unobs += 1;
            let p = [c[0] as f64, c[1] as f64, c[2] as f64];
            let v = q_view[i];
            if views[v].boxes.iter().zip(&radii[v]).any(|(b, &r)| near_box(b, r, p)) {
                inside += 1;
            }
        }
    }
    if unobs == 0 {
        return None;
    }
    let r = (ks / 2) as i64;
    let (mut n, mut e_vis, mut e_hal) = (0usize, 0f64, 0f64);
    for (b, v) in views.iter().enumerate() {
        let (rows, instances) = &per_view[b];
        // The view's Q_unobs centres and their loss-level cells.
        let unobs_b: Vec<([f32; 3], [i64; 3])> = q_centres
            .iter()
            .enumerate()
            .filter(|&(i, _)| q_view[i] == b && q_kind[i] == QKind::Unobs)
            .map(|(_, c)| {
                let g = [
                    ((c[0] / GRID).floor() as i64 - v.origin[0]).div_euclid(LOSS_STRIDE as i64),
                    ((c[1] / GRID).floor() as i64 - v.origin[1]).div_euclid(LOSS_STRIDE as i64),
                    ((c[2] / GRID).floor() as i64 - v.origin[2]).div_euclid(LOSS_STRIDE as i64),
                ];
                (*c, g)
            })
            .collect();
        let view_pts: Vec<[f64; 3]> = v.points.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect();
        for (bx, &rad) in v.boxes.iter().zip(&radii[b]) {
            // The object's observed returns (all of the view's points: the LiDAR's visible surface).
            let pts: Vec<[f64; 3]> = view_pts.iter().copied().filter(|p| near_box(bx, rad, *p)).collect();
            if pts.len() < 5 {
                continue;
            }
            // The pseudo-instance with most voxels in the box.
            let best = instances
                .iter()
                .map(|ins| {
                    (
                        ins.iter()
                            .filter(|&&j| {
                                let x = t_xyz[rows[j]];
                                near_box(bx, rad, [x[0] as f64, x[1] as f64, x[2] as f64])
                            })
                            .count(),
                        ins,
                    )
                })
                .max_by_key(|(c, _)| *c);
            let Some((hits, ins)) = best else { continue };
            if hits == 0 {
                continue;
            }
            let cells: crate::geom::hash::FxHashSet<[i64; 3]> = ins.iter().map(|&j| t_grid[rows[j]]).collect();
            let (mut lo, mut hi) = ([i64::MAX; 3], [i64::MIN; 3]);
            for c in &cells {
                for a in 0..3 {
                    lo[a] = lo[a].min(c[a] - r);
                    hi[a] = hi[a].max(c[a] + r);
                }
            }
            // Q_unobs cell of this view within the dilation of the instance.
            let near = |g: &[i64; 3]| -> bool {
                (0..3).all(|a| (lo[a]..=hi[a]).contains(&g[a]))
                    && (-r..=r).any(|dx| (-r..=r).any(|dy| (-r..=r).any(|dz| cells.contains(&[g[0] + dx, g[1] + dy, g[2] + dz]))))
            };
            let mut acc = [0f64; 2];
            let mut m = 0usize;
            for &j in ins {
                let x = t_xyz[rows[j]];
                acc[0] += x[0] as f64;
                acc[1] += x[1] as f64;
                m += 1;
            }
            for (c, g) in &unobs_b {
                if near(g) {
                    acc[0] += c[0] as f64;
                    acc[1] += c[1] as f64;
                    m += 1;
                }
            }
            let vc = pts.iter().fold([0f64; 2], |a, p| [a[0] + p[0], a[1] + p[1]]);
            let vc = [vc[0] / pts.len() as f64, vc[1] / pts.len() as f64];
            let hc = [acc[0] / m as f64, acc[1] / m as f64];
            e_vis += ((vc[0] - bx.center[0]).powi(2) + (vc[1] - bx.center[1]).powi(2)).sqrt();
            e_hal += ((hc[0] - bx.center[0]).powi(2) + (hc[1] - bx.center[1]).powi(2)).sqrt();
            n += 1;
        }
    }
    Some(Quality {
        unobs_in_box: inside as f64 / unobs as f64,
        objects: n,
        visible_centroid_err: if n > 0 { e_vis / n as f64 } else { f64::NAN },
        halluc_centroid_err: if n > 0 { e_hal / n as f64 } else { f64::NAN },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_overwrite_and_asymmetric_targets() {
        let kind = [QKind::Vis, QKind::Mask, QKind::Unobs, QKind::Vis];
        let enc = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).view([4, 1]);
        let pred = Tensor::from_slice(&[10.0f32, 20.0, 30.0, 40.0]).view([4, 1]);
        // Student: visible tokens unchanged, predictor output elsewhere.
        let enc_vis = Tensor::from_slice(&[1.0f32, 4.0]).view([2, 1]);
        let s: Vec<f32> = Vec::try_from(&overwrite_visible(&enc_vis, &pred, &kind).view([-1])).unwrap();
        assert_eq!(s, vec![1.0, 20.0, 30.0, 4.0]);
        // Teacher: encoder on every occupied query (visible and masked), predictor only on Q_unobs.
        let enc_occ = Tensor::from_slice(&[1.0f32, 2.0, 4.0]).view([3, 1]);
        let pred_unobs = Tensor::from_slice(&[30.0f32]).view([1, 1]);
        let _ = &enc;
        let t: Vec<f32> = Vec::try_from(&teacher_targets(&enc_occ, &pred_unobs, &kind).view([-1])).unwrap();
        assert_eq!(t, vec![1.0, 2.0, 30.0, 4.0]);
    }
}
