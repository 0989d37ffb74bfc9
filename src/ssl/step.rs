//! One self-supervised training step (spec §6.3), for DOS, PointINS and GhostPoint alike:
//! teacher on the full views, student on the block-masked views, Softmap distillation on V^vis,
//! then (after the first warm-up stage) PIT/clustered offsets on V^vis and GhostPoint's
//! predictor-level distillation on the sampled neighbourhoods Q \ Q_vis.
use crate::error::{Error, Result};
use crate::geom::knn::knn_idw;
use crate::nn::ptv3::{PointBatch, Upcast};
use crate::ssl::config::{Method, PredictorSemLoss, SslConfig, TokenInit, UnobsOffsetTarget, Variant};
use crate::ssl::ground::ground_points;
use crate::ssl::instances::discover;
use crate::ssl::losses::offset_loss;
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

/// The four terms of Eq. total (zero tensors where a term is off).
pub struct LossParts {
    pub sem_vis: Tensor,
    pub geo_vis: Tensor,
    pub sem_nvis: Tensor,
    pub geo_nvis: Tensor,
    pub lambda: f64,
}

impl LossParts {
    /// L = L_sem,vis + λ L_geo,vis + L_sem,¬vis + λ L_geo,¬vis.
    pub fn total(&self) -> Tensor {
        &self.sem_vis + &self.geo_vis * self.lambda + &self.sem_nvis + &self.geo_nvis * self.lambda
    }
}

/// Identity overwrite (paper §3.2): the predictor's outputs are kept only on Q \ Q_vis; visible
/// queries keep their encoder tokens.
pub fn overwrite_visible(tokens: &Tensor, predicted: &Tensor, kind: &[QKind]) -> Tensor {
    let vis =
        Tensor::from_slice(&kind.iter().map(|k| *k == QKind::Vis).collect::<Vec<_>>()).to_device(tokens.device()).unsqueeze(1);
    tokens.where_self(&vis, predicted)
}

/// Asymmetric teacher targets: encoder features on occupied queries (Q ∩ V^o), the teacher
/// predictor's hallucinations on Q_unobs.
pub fn teacher_targets(encoder_tokens: &Tensor, predicted: &Tensor, kind: &[QKind]) -> Tensor {
    let occ = Tensor::from_slice(&kind.iter().map(|k| *k != QKind::Unobs).collect::<Vec<_>>())
        .to_device(encoder_tokens.device())
        .unsqueeze(1);
    encoder_tokens.where_self(&occ, predicted)
}

/// The losses and counters of a step.
#[derive(Debug, Default)]
pub struct StepStats {
    pub sem_vis: f64,
    pub geo_vis: f64,
    pub sem_nvis: f64,
    pub geo_nvis: f64,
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
        return Ok((LossParts { sem_vis: l_sem_vis, geo_vis: zero(), sem_nvis: zero(), geo_nvis: zero(), lambda }, st));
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
    for b in 0..views.len() {
        let rows: Vec<usize> = (0..n_o).filter(|&i| t_batch[i] == b as i64).collect();
        let xyz: Vec<[f32; 3]> = rows.iter().map(|&i| t_xyz[i]).collect();
        let ground = ground_points(&xyz, &cfg.ground);
        let offs: Vec<[f32; 3]> = rows.iter().map(|&i| t_off[i]).collect();
        let feats = tu.feat.index_select(0, &t_i64(&rows.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev));
        let d = discover(&xyz, &feats, &offs, &ground, &cfg.cluster, cfg.pit_mu, cfg.pit_sigma, rng);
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
    let early = |st: StepStats, sem_vis: Tensor, geo_vis: Tensor| {
        Ok((LossParts { sem_vis, geo_vis, sem_nvis: zero(), geo_nvis: zero(), lambda }, st))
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
    // 11. Student tokens: encoder features on Q_vis, k-NN interpolation (or the mask token) elsewhere.
    let s_batch = vec_i64(&su.batch);
    let s_xyz = rows3(&su.coord);
    let f_tok = if detach { f.detach() } else { f.shallow_clone() };
    let k = match cfg.token_init {
        TokenInit::Knn { k } => k,
        TokenInit::MaskToken => 1,
    };
    let m_total = q.cells.len();
    // k-NN (student: from V^vis; teacher: from V^o) for every query, view by view, as global rows.
    let mut s_idx = vec![0u32; m_total * k];
    let mut s_w = vec![0f32; m_total * k];
    let mut t_idx = vec![0u32; m_total * k];
    let mut t_w = vec![0f32; m_total * k];
    for (b, &end) in q.offsets.iter().enumerate() {
        let start = if b == 0 { 0 } else { q.offsets[b - 1] };
        let view = q.view[start] as i64;
        let svis: Vec<usize> = (0..s_batch.len()).filter(|&i| s_batch[i] == view).collect();
        let tocc: Vec<usize> = (0..n_o).filter(|&i| t_batch[i] == view).collect();
        let src_s: Vec<[f32; 3]> = svis.iter().map(|&i| s_xyz[i]).collect();
        let src_t: Vec<[f32; 3]> = tocc.iter().map(|&i| t_xyz[i]).collect();
        let qs = &q.centres[start..end];
        let (si, sw) = knn_idw(&src_s, qs, k);
        let (ti, tw) = knn_idw(&src_t, qs, k);
        for j in 0..qs.len() * k {
            s_idx[start * k + j] = svis[si[j] as usize] as u32;
            s_w[start * k + j] = sw[j];
            t_idx[start * k + j] = tocc[ti[j] as usize] as u32;
            t_w[start * k + j] = tw[j];
        }
    }
    let is_vis: Vec<bool> = q.kind.iter().map(|x| *x == QKind::Vis).collect();
    let is_occ: Vec<bool> = q.kind.iter().map(|x| *x != QKind::Unobs).collect();
    let vis_mask = Tensor::from_slice(&is_vis).to_device(dev).unsqueeze(1);
    let occ_mask = Tensor::from_slice(&is_occ).to_device(dev).unsqueeze(1);
    // Rows of the encoders' outputs for occupied queries (0 where not applicable; masked below).
    let s_row: Vec<i64> = (0..m_total).map(|i| if is_vis[i] { o_to_vis[&(q.occ[i] as usize)] as i64 } else { 0 }).collect();
    let t_row: Vec<i64> = (0..m_total).map(|i| if is_occ[i] { q.occ[i] } else { 0 }).collect();
    let s_enc = f_tok.index_select(0, &t_i64(&s_row, dev)); // [M, C]
    let s_init = match student.predictor.as_ref().and_then(|p| p.mask_token.as_ref()) {
        Some(m) => m.unsqueeze(0).expand([m_total as i64, -1], false),
        None => interpolate(&f_tok, &s_idx, &s_w, k),
    };
    let tokens = s_enc.where_self(&vis_mask, &s_init); // [M, C]
    let t_tokens = tch::no_grad(|| {
        let t_enc = tu.feat.index_select(0, &t_i64(&t_row, dev));
        let t_init = match teacher.predictor.as_ref().and_then(|p| p.mask_token.as_ref()) {
            Some(m) => m.unsqueeze(0).expand([m_total as i64, -1], false),
            None => interpolate(&tu.feat, &t_idx, &t_w, k),
        };
        t_enc.where_self(&occ_mask, &t_init)
    });
    st.t_sample = t0.elapsed().as_secs_f64();
    // 12. Student predictor, identity overwrite on Q_vis.
    let t0 = Instant::now();
    let h = match &student.predictor {
        Some(p) => p.forward(&tokens, &q.cells, &q.centres, &q.offsets, rng, true)?,
        None => tokens.shallow_clone(),
    };
    let h = overwrite_visible(&tokens, &h, &q.kind);
    // 13. Teacher targets: encoder on occupied, predictor on unobserved.
    let t_h = tch::no_grad(|| -> Result<Tensor> {
        let th = match &teacher.predictor {
            Some(p) => p.forward(&t_tokens, &q.cells, &q.centres, &q.offsets, &mut rng.clone(), true)?,
            None => t_tokens.shallow_clone(),
        };
        Ok(teacher_targets(&t_tokens, &th, &q.kind))
    })?;
    // The loss set: Q \ Q_vis, or Q_mask only (no hallucination), or |Q_mask| draws (swap).
    let nvis: Vec<usize> = (0..q.kind.len()).filter(|&i| q.kind[i] != QKind::Vis).collect();
    let loss_rows: Vec<usize> = match cfg.variant {
        Variant::NoHallucination => nvis.iter().copied().filter(|&i| q.kind[i] == QKind::Mask).collect(),
        Variant::Swap => {
            let mut p = nvis.clone();
            rng.shuffle(&mut p);
            p.truncate(st.q_mask);
            p.sort_unstable();
            p
        }
        _ => nvis,
    };
    if loss_rows.is_empty() {
        st.t_predictor = t0.elapsed().as_secs_f64();
        return early(st, l_sem_vis, l_geo_vis);
    }
    let lr_t = t_i64(&loss_rows.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev);
    let pi = student.sem.forward(&h.index_select(0, &lr_t));
    let dg = student.off.forward(&h.index_select(0, &lr_t));
    let (zt_q, ot_q) = tch::no_grad(|| {
        let th = t_h.index_select(0, &lr_t);
        (teacher.sem.forward(&th), teacher.off.forward(&th))
    });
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
    st.quality = measure_quality(views, &per_view, &t_xyz, &t_grid, &q.centres, &q.kind, &q.view, cfg.neighbourhood.ks);
    if dump {
        let dg_all = tch::no_grad(|| student.off.forward(&h));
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
    Ok((LossParts { sem_vis: l_sem_vis, geo_vis: l_geo_vis, sem_nvis: l_sem_nvis, geo_nvis: l_geo_nvis, lambda }, st))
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
    let (mut inside, mut unobs) = (0usize, 0usize);
    for (i, c) in q_centres.iter().enumerate() {
        if q_kind[i] == QKind::Unobs {
            unobs += 1;
            let p = [c[0] as f64, c[1] as f64, c[2] as f64];
            if views[q_view[i]].boxes.iter().any(|b| b.contains(p)) {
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
        for bx in &v.boxes {
            // The object's observed returns (all of the view's points: the LiDAR's visible surface).
            let pts: Vec<[f64; 3]> =
                v.points.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).filter(|p| bx.contains(*p)).collect();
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
                                bx.contains([x[0] as f64, x[1] as f64, x[2] as f64])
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
            let near = |c: &[f32; 3]| -> bool {
                // Q_unobs cell of this view within the dilation of the instance.
                let g = [
                    ((c[0] / GRID).floor() as i64 - v.origin[0]).div_euclid(LOSS_STRIDE as i64),
                    ((c[1] / GRID).floor() as i64 - v.origin[1]).div_euclid(LOSS_STRIDE as i64),
                    ((c[2] / GRID).floor() as i64 - v.origin[2]).div_euclid(LOSS_STRIDE as i64),
                ];
                (-r..=r).any(|dx| (-r..=r).any(|dy| (-r..=r).any(|dz| cells.contains(&[g[0] + dx, g[1] + dy, g[2] + dz]))))
            };
            let mut acc = [0f64; 2];
            let mut m = 0usize;
            for &j in ins {
                let x = t_xyz[rows[j]];
                acc[0] += x[0] as f64;
                acc[1] += x[1] as f64;
                m += 1;
            }
            for (i, c) in q_centres.iter().enumerate() {
                if q_view[i] == b && q_kind[i] == QKind::Unobs && near(c) {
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
        let s: Vec<f32> = Vec::try_from(&overwrite_visible(&enc, &pred, &kind).view([-1])).unwrap();
        assert_eq!(s, vec![1.0, 20.0, 30.0, 4.0]);
        // Teacher: encoder on every occupied query (visible and masked), predictor only on Q_unobs.
        let t: Vec<f32> = Vec::try_from(&teacher_targets(&enc, &pred, &kind).view([-1])).unwrap();
        assert_eq!(t, vec![1.0, 2.0, 30.0, 4.0]);
    }
}
