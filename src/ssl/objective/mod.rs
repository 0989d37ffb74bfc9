//! One self-supervised training step (paper Fig. 2, spec §6.3), for DOS, PointINS and GhostPoint
//! alike, as typed phases read top to bottom:
//!
//! 1. teacher on the full views, student on the block-masked views ([`encoder::encode`]);
//! 2. the V^vis ⊆ V^o join by cell key ([`join::VisJoin`]);
//! 3. L_sem,vis: Softmap distillation on V^vis ([`encoder::sem_vis`]); for DOS / PointINS also the
//!    cross-view term, student of one view against the teacher of the other ([`cross`]);
//! 4. PointINS' pseudo-instances and offset targets on V^o ([`encoder::discover_instances`]), then
//!    L_geo,vis (and its cross-view term, and the "+Box regression" term);
//! 5. GhostPoint: the query set Q around the visible instances ([`query::QuerySet`]), its tokens
//!    ([`tokens`]), the predictor with identity overwrite on Q_vis, and the predictor-level terms
//!    against the asymmetric teacher targets ([`predictor`]);
//! 6. diagnostics: hallucination quality ([`quality`]) and the step dump ([`dump`]).
//!
//! Which phases run is decided by the per-branch schedules ([`crate::ssl::schedules::Branches`]).
pub mod cross;
pub mod dump;
pub mod encoder;
pub mod join;
pub mod predictor;
pub mod quality;
pub mod query;
pub mod tokens;

use crate::data::transforms::ViewTransform;
use crate::error::{Error, Result};
use crate::nn::ptv3::{PointBatch, Ptv3Config};
use crate::records::pretrain::{Counts, LossValues, Quality, Timings};
use crate::ssl::config::{Method, SslConfig, Variant};
use crate::ssl::model::SslNet;
use crate::ssl::neighbourhood::QKind;
use crate::ssl::schedules::{Branch, Branches};
use crate::nn::span;
use crate::util::progress::{timed, Timed};
use crate::util::rng::Rng;
use tch::{Kind, Tensor};

/// One augmented, grid-sampled view with its student mask. Views come in pairs of the same scan
/// (rows 2i and 2i + 1), which the cross-view terms rely on.
#[derive(Debug, Clone)]
pub struct ViewInput {
    pub points: Vec<[f32; 5]>,
    /// Input-grid coordinates (grid-sample minimum subtracted).
    pub grid: Vec<[i32; 3]>,
    /// The subtracted minimum: metric = (grid + origin) · voxel.
    pub origin: [i64; 3],
    /// Student keeps the point.
    pub visible: Vec<bool>,
    /// The view's augmentation: `p_view = A · p_scan + t` (jitter aside).
    pub transform: ViewTransform,
    /// Ground-truth boxes in the view frame, when the source has them (only for measuring
    /// hallucination quality; never used by the losses).
    pub boxes: Vec<crate::geom::boxes::Box3d>,
    /// The view's random key, from its scan's loader stream: everything a step draws for this view
    /// (drop-path masks, k-means seeds, the neighbourhood sample) comes from (step, key), so it does
    /// not depend on the view's batch-mates or on which rank reads it.
    pub key: u64,
}

/// The input grid and the loss level derived from it and the encoder's stage layout: the up-cast
/// output sits `stride = 2^level` input cells wide (0.05 m × 4 = 0.2 m for 5 stages and up-cast 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossGrid {
    /// Input grid size (m), `model.grid_size`.
    pub voxel: f64,
    /// Input cells per loss cell.
    pub stride: i32,
}

impl LossGrid {
    pub fn from_model(model: &Ptv3Config) -> Result<LossGrid> {
        let level = model.upcast_target_level().ok_or_else(|| {
            Error::config("model.mode", "pretraining needs the encoder-only mode with up-cast (type: encoder-only)")
        })?;
        Ok(LossGrid { voxel: model.grid_size, stride: 1 << level })
    }

    /// Loss cell edge (m).
    pub fn cell(&self) -> f64 {
        self.voxel * self.stride as f64
    }

    /// Metric centre of loss cell `c` of a view with grid origin `origin`.
    pub fn centre(&self, c: [i64; 3], origin: [i64; 3]) -> [f32; 3] {
        let (v, s) = (self.voxel, self.stride as i64);
        std::array::from_fn(|a| (((c[a] * s + origin[a]) as f64 + 0.5 * s as f64) * v) as f32)
    }

    /// Loss cell of a metric point of a view with grid origin `origin`.
    pub fn cell_of(&self, p: [f32; 3], origin: [i64; 3]) -> [i64; 3] {
        std::array::from_fn(|a| ((p[a] as f64 / self.voxel).floor() as i64 - origin[a]).div_euclid(self.stride as i64))
    }
}

/// The terms of Eq. total, each a scalar tensor (zero where a term is off).
pub struct LossParts {
    pub sem_vis: Tensor,
    pub geo_vis: Tensor,
    /// DOS / PointINS cross-view terms (None: same view only, as GhostPoint).
    pub sem_cross: Option<Tensor>,
    pub geo_cross: Option<Tensor>,
    pub sem_nvis: Tensor,
    pub geo_nvis: Tensor,
    pub lambda: f64,
    /// "+Box regression" term and its weight λ_box (0 when off).
    pub box_reg: Tensor,
    pub box_weight: f64,
}

impl LossParts {
    fn zeros(dev: tch::Device, lambda: f64) -> LossParts {
        let z = || Tensor::zeros([], (Kind::Float, dev));
        LossParts {
            sem_vis: z(),
            geo_vis: z(),
            sem_cross: None,
            geo_cross: None,
            sem_nvis: z(),
            geo_nvis: z(),
            lambda,
            box_reg: z(),
            box_weight: 0.0,
        }
    }

    /// L = L_sem + λ L_geo + L_sem,¬vis + λ L_geo,¬vis (+ λ_box L_box), where L_sem and L_geo are the
    /// same-view terms, or with cross-view terms ½ same-view + ½ cross-view (DOS, PointINS).
    pub fn total(&self) -> Tensor {
        let half = |same: &Tensor, cross: &Option<Tensor>| match cross {
            Some(c) => (same + c) * 0.5,
            None => same.shallow_clone(),
        };
        half(&self.sem_vis, &self.sem_cross)
            + half(&self.geo_vis, &self.geo_cross) * self.lambda
            + &self.sem_nvis
            + &self.geo_nvis * self.lambda
            + &self.box_reg * self.box_weight
    }

    /// Host values of every term.
    pub fn values(&self) -> LossValues {
        let v = |t: &Tensor| t.double_value(&[]);
        LossValues {
            total: v(&self.total()),
            sem_vis: v(&self.sem_vis),
            geo_vis: v(&self.geo_vis),
            sem_cross: self.sem_cross.as_ref().map(v),
            geo_cross: self.geo_cross.as_ref().map(v),
            sem_nvis: v(&self.sem_nvis),
            geo_nvis: v(&self.geo_nvis),
            box_reg: v(&self.box_reg),
        }
    }
}

/// What one step computed besides the loss tensors.
#[derive(Debug, Default)]
pub struct StepStats {
    pub losses: LossValues,
    pub counts: Counts,
    pub timings: Timings,
    pub quality: Quality,
    /// Internals of the step for `--dump-every` (filled when requested).
    pub dump: Vec<(String, Tensor)>,
}

/// The random streams of one step, all derived from the step's generator: one per phase for what
/// is drawn once for the whole batch (the curve shuffles, each drop-path call's key), and one per
/// view and phase for what is drawn per view (its drop-path rows, k-means seeds, neighbourhood
/// sample, "swap" subset), keyed by [`ViewInput::key`]. A view's draws therefore do not depend on
/// its batch-mates, nor on how the batch is split into micro-batches or over ranks.
#[derive(Debug, Clone, Copy)]
pub struct StepRng {
    seed: u64,
}

/// What a [`StepRng`] stream is for.
#[derive(Debug, Clone, Copy)]
#[repr(u64)]
pub enum Draw {
    /// Teacher and student encoders (the same curve shuffles for both).
    Encoders = 1,
    Cluster = 2,
    Query = 3,
    StudentPredictor = 4,
    TeacherPredictor = 5,
    Swap = 6,
}

impl StepRng {
    /// The streams of a step whose generator is `rng` (which is not advanced).
    pub fn new(rng: &Rng) -> StepRng {
        StepRng { seed: rng.clone().next_u64() }
    }
    /// The batch-wide stream of `d`.
    pub fn shared(&self, d: Draw) -> Rng {
        Rng::derived(self.seed, &[d as u64])
    }
    /// The stream of `d` for the view with key `key`.
    pub fn view(&self, d: Draw, key: u64) -> Rng {
        Rng::derived(self.seed, &[d as u64, key])
    }
}

/// Build the teacher (full) and student (visible) batches of the views, with the views' keys.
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
    let keys: Vec<u64> = views.iter().map(|v| v.key).collect();
    Ok((
        PointBatch::from_parts(&tp, &tg, &to, dev)?.with_keys(&keys)?,
        PointBatch::from_parts(&sp, &sg, &so, dev)?.with_keys(&keys)?,
    ))
}

/// The total loss of one step and its statistics (see [`ssl_loss_parts`]).
pub fn ssl_loss(
    student: &SslNet,
    teacher: &SslNet,
    cfg: &SslConfig,
    views: &[ViewInput],
    branches: Branches,
    rng: &Rng,
    dump: bool,
) -> Result<(Tensor, StepStats)> {
    let (parts, st) = ssl_loss_parts(student, teacher, cfg, views, branches, rng, dump)?;
    Ok((parts.total(), st))
}

/// Every term of one step separately. `branches` decides which terms are on; `rng` is the step's
/// generator ([`StepRng`]); with `dump`, the step's internals are returned in [`StepStats::dump`].
/// With the batch spread over ranks ([`crate::nn::span`]) each term is this rank's share, and every
/// decision to skip a term is taken on counts over all ranks.
pub fn ssl_loss_parts(
    student: &SslNet,
    teacher: &SslNet,
    cfg: &SslConfig,
    views: &[ViewInput],
    branches: Branches,
    rng: &Rng,
    dump: bool,
) -> Result<(LossParts, StepStats)> {
    let dev = student.encoder.device();
    let grid = student.grid;
    let mut st = StepStats::default();
    let mut parts = LossParts::zeros(dev, cfg.lambda());
    let (tb, sb) = batches(views, dev)?;
    let draws = StepRng::new(rng);
    // 1. Encoders.
    let t0 = timed("teacher");
    let t = encoder::encode_teacher(teacher, &tb, views, grid, &draws.shared(Draw::Encoders))?;
    st.timings.teacher_ms = ms(t0);
    let t0 = timed("student");
    let s = encoder::encode_student(student, &sb, views, grid, &mut draws.shared(Draw::Encoders))?;
    st.timings.student_ms = ms(t0);
    // 2. V^vis ⊆ V^o.
    let join = join::VisJoin::new(&t.keys, &s.keys)?;
    // 3. Softmaps on V^vis (and across views).
    let (sem_vis, sinkhorn_err, target) = encoder::sem_vis_target(&t.z, &s.z, &join, cfg)?;
    parts.sem_vis = sem_vis;
    st.counts.sinkhorn_err = sinkhorn_err;
    st.counts.top1_agreement = Some(encoder::top1_agreement(&target, &s.z));
    (st.counts.n_o, st.counts.n_vis) = (t.keys.len(), s.keys.len());
    let cross = if cfg.cross_view() {
        let m = cross::CrossMatch::new(views, &s.batch, &s.xyz, &t.batch, &t.xyz, cfg.cross_view_radius)?;
        st.counts.cross_matched = Some(m.student.len());
        parts.sem_cross = Some(cross::sem_cross(&t.z, &s.z, &m, cfg)?);
        Some(m)
    } else {
        None
    };
    let ghost = cfg.method == Method::Ghostpoint && branches.predictor.is_on();
    if cfg.method == Method::Dos || !(branches.geo.is_on() || ghost) {
        return finish(parts, st);
    }
    // 4. Pseudo-instances and offsets on V^vis.
    let t0 = timed("cluster");
    let inst = encoder::discover_instances(&t, views, cfg, grid, |key| draws.view(Draw::Cluster, key));
    st.timings.cluster_ms = ms(t0);
    st.counts.n_instances = inst.views.iter().map(|v| v.instances.len()).sum();
    st.counts.n_boxes = inst.n_boxes;
    st.counts.mean_pit_magnitude = inst.mean_pit_magnitude;
    let purity = quality::instance_purity(views, &inst, &t.xyz);
    st.quality.instance_purity = purity;
    if branches.geo.is_on() {
        let f_geo = detach_if(&s.f, branches.geo);
        let o_s = student.off.forward(&f_geo);
        let (geo_vis, len) = encoder::geo_vis(&o_s, &join, &inst)?;
        parts.geo_vis = geo_vis;
        st.counts.offset_target_len_vis = len;
        if let Some(m) = &cross {
            parts.geo_cross = Some(cross::geo_cross(&o_s, m, &inst, views)?);
        }
        if let (Some(bc), Some(head)) = (&cfg.box_regression, &student.boxes) {
            parts.box_reg = encoder::box_term(head, &f_geo, &join, &inst, bc.beta)?;
            parts.box_weight = bc.weight;
        }
    }
    if !ghost {
        return finish(parts, st);
    }
    // 5. GhostPoint: Q, tokens, predictor, predictor-level terms.
    let t0 = timed("sample");
    let mut q =
        query::QuerySet::sample(&inst, &t.grid, &join, views, grid, &cfg.neighbourhood, |key| draws.view(Draw::Query, key));
    if cfg.variant == Variant::NoHallucination {
        // The paper's "no hallucination" row: the predictor sees masked observed voxels only.
        q = q.without_unobs();
    }
    st.counts.q_vis = q.count(QKind::Vis);
    st.counts.q_mask = q.count(QKind::Mask);
    st.counts.q_unobs = q.count(QKind::Unobs);
    if span::count(st.counts.q_mask + st.counts.q_unobs)? == 0 {
        st.timings.sample_ms = ms(t0);
        return finish(parts, st);
    }
    let f_tok = detach_if(&s.f, branches.predictor);
    let x0 = tokens::student_tokens(student, &f_tok, &s, &join, &q, cfg.token_init);
    st.timings.sample_ms = ms(t0);
    let t0 = timed("predictor");
    let g = predictor::student_predict(student, &x0, &q, &mut draws.shared(Draw::StudentPredictor))?;
    let loss_rows = predictor::loss_set(&q, cfg.variant, |key| draws.view(Draw::Swap, key));
    if span::count(loss_rows.len())? == 0 {
        st.timings.predictor_ms = ms(t0);
        return finish(parts, st);
    }
    let targets = predictor::teacher_targets(teacher, &t, &q, &loss_rows, cfg, &draws.shared(Draw::TeacherPredictor), dump)?;
    let terms = predictor::terms(student, &g, &q, &loss_rows, &targets, &inst, cfg)?;
    parts.sem_nvis = terms.sem;
    parts.geo_nvis = terms.geo;
    st.counts.offset_target_len_unobs = terms.unobs_target_len;
    st.timings.predictor_ms = ms(t0);
    // 6. Diagnostics.
    let t0 = timed("quality");
    st.quality = crate::records::pretrain::Quality {
        instance_purity: purity,
        ..quality::measure(views, &inst, &t.xyz, &t.grid, &q, cfg.neighbourhood.ks, grid)
    };
    st.timings.quality_ms = ms(t0);
    if dump {
        let h = predictor::student_features(student, &g, &f_tok, &join, &q);
        st.dump = dump::step_dump(student, views, &t, &join, &inst, &q, &h, targets.unobs_all.as_ref(), grid);
    }
    finish(parts, st)
}

fn finish(parts: LossParts, mut st: StepStats) -> Result<(LossParts, StepStats)> {
    st.losses = parts.values();
    Ok((parts, st))
}

fn ms(t0: Timed) -> f64 {
    t0.ms()
}

/// The student features a branch reads: detached from the encoder while the branch is.
fn detach_if(f: &Tensor, b: Branch) -> Tensor {
    if b == Branch::Detached {
        f.detach()
    } else {
        f.shallow_clone()
    }
}

pub(crate) fn t_i64(v: &[i64], dev: tch::Device) -> Tensor {
    Tensor::from_slice(v).to_device(dev)
}

pub(crate) fn rows3(t: &Tensor) -> Vec<[f32; 3]> {
    let v: Vec<f32> =
        Vec::try_from(&t.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous().view([-1])).unwrap_or_default();
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

pub(crate) fn rows3_i64(t: &Tensor) -> Vec<[i64; 3]> {
    let v: Vec<i64> = Vec::try_from(&t.to_device(tch::Device::Cpu).contiguous().view([-1])).unwrap_or_default();
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

pub(crate) fn vec_i64(t: &Tensor) -> Vec<i64> {
    Vec::try_from(&t.to_device(tch::Device::Cpu).contiguous().view([-1])).unwrap_or_default()
}

/// Rows where `take_a` holds come from `a` in order, the others from `b` (in order, or, with
/// `b_full`, `b` has every row and only the others are read).
pub(crate) fn merge_rows(take_a: &[bool], a: &Tensor, b: &Tensor, b_full: bool) -> Tensor {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loss_grid_follows_the_stage_layout() {
        // 5 stages, up-cast 2 → level 2 → 0.05 × 4 = 0.2 m; up-cast 1 → level 3 → 0.4 m.
        let m = Ptv3Config::tiny().with_mode(crate::nn::ptv3::config::Ptv3Mode::EncoderOnly { up_cast_level: 2 });
        let g = LossGrid::from_model(&m).unwrap();
        assert_eq!((g.voxel, g.stride), (0.05, 4));
        assert!((g.cell() - 0.2).abs() < 1e-9);
        let m1 = m.clone().with_mode(crate::nn::ptv3::config::Ptv3Mode::EncoderOnly { up_cast_level: 1 });
        assert_eq!(LossGrid::from_model(&m1).unwrap().stride, 8);
        // Cell 3 with origin −10 spans input cells [2, 6) → metric [0.10, 0.30): centre 0.20 m.
        let c = g.centre([3, 0, -1], [-10, 0, 0]);
        assert!((c[0] - 0.20).abs() < 1e-6 && (c[1] - 0.10).abs() < 1e-6 && (c[2] + 0.10).abs() < 1e-6, "{c:?}");
        assert_eq!(g.cell_of(c, [-10, 0, 0]), [3, 0, -1]);
        assert!(LossGrid::from_model(&m.with_mode(crate::nn::ptv3::config::Ptv3Mode::EncoderDecoder)).is_err());
    }

    #[test]
    fn cross_view_halves_the_terms() {
        let s = |v: f32| Tensor::from_slice(&[v]).view([]);
        let mut p = LossParts::zeros(tch::Device::Cpu, 0.25);
        p.sem_vis = s(2.0);
        p.geo_vis = s(4.0);
        assert!((p.total().double_value(&[]) - (2.0 + 0.25 * 4.0)).abs() < 1e-6);
        p.sem_cross = Some(s(1.0));
        p.geo_cross = Some(s(0.0));
        // ½(2 + 1) + 0.25 · ½(4 + 0) = 1.5 + 0.5.
        assert!((p.total().double_value(&[]) - 2.0).abs() < 1e-6);
        p.sem_nvis = s(1.0);
        p.geo_nvis = s(2.0);
        assert!((p.total().double_value(&[]) - 3.5).abs() < 1e-6);
    }
}
