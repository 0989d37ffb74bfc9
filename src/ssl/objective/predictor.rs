//! GhostPoint's predictor-level phase (paper §3.2–3.3, spec §6.3 steps 12–13): the student predictor
//! G on Q with identity overwrite on Q_vis, the loss set (Q \ Q_vis, or the ablations' subsets), the
//! asymmetric teacher targets (teacher heads on encoder features for occupied queries, on the teacher
//! predictor's hallucinations for Q_unobs) and the two terms of Eqs. sem / geo on Q \ Q_vis.
use super::encoder::{Instances, TeacherOut};
use super::join::VisJoin;
use super::query::QuerySet;
use super::tokens::teacher_tokens;
use super::{merge_rows, rows3, t_i64};
use crate::error::Result;
use crate::ssl::config::{PredictorSemLoss, SslConfig, UnobsOffsetTarget, Variant};
use crate::ssl::losses::offset_loss;
use crate::ssl::model::SslNet;
use crate::ssl::neighbourhood::QKind;
use crate::ssl::pit::pit_offsets;
use crate::ssl::softmap::{log_softmap, row_kl, softmap_kl, zipf_sinkhorn};
use crate::nn::span;
use crate::util::rng::Rng;
use tch::{Kind, Tensor};

/// Identity overwrite (paper §3.2): the predictor's outputs are kept only on Q \ Q_vis; visible
/// queries keep their encoder tokens. `encoder_vis` holds the Q_vis rows' encoder tokens in Q order.
pub fn overwrite_visible(encoder_vis: &Tensor, predicted: &Tensor, kind: &[QKind]) -> Tensor {
    merge_rows(&kind.iter().map(|k| *k == QKind::Vis).collect::<Vec<_>>(), encoder_vis, predicted, true)
}

/// Asymmetric teacher targets: encoder features (or what the heads made of them) on occupied
/// queries (rows of `encoder_occ` in Q order), the teacher predictor's hallucinations on Q_unobs
/// (rows of `predicted_unobs` in Q order).
pub fn asymmetric_targets(encoder_occ: &Tensor, predicted_unobs: &Tensor, kind: &[QKind]) -> Tensor {
    merge_rows(&kind.iter().map(|k| *k != QKind::Unobs).collect::<Vec<_>>(), encoder_occ, predicted_unobs, false)
}

/// The student predictor's blocks on Q: `[M, C_G]` before `proj_out` (`[M, C]`, the tokens
/// themselves, without a predictor; `[0, ·]` when this rank's views have no query). The terms read
/// only Q \ Q_vis, where the identity overwrite keeps G's output, so the overwrite is applied only
/// where all of Q is wanted ([`student_features`]).
pub fn student_predict(student: &SslNet, x0: &Tensor, q: &QuerySet, rng: &mut Rng) -> Result<Tensor> {
    match &student.predictor {
        Some(p) if !q.is_empty() => p.forward_blocks(x0, &q.cells, &q.centres, &q.offsets, Some(&q.keys), rng, true),
        _ => Ok(x0.shallow_clone()),
    }
}

/// The student's features on all of Q `[M, C]`: G's output with the identity overwrite (encoder
/// features kept on Q_vis), from the blocks' output `g` of [`student_predict`].
pub fn student_features(student: &SslNet, g: &Tensor, f_tok: &Tensor, join: &VisJoin, q: &QuerySet) -> Tensor {
    let vis: Vec<i64> =
        q.rows_of(QKind::Vis).iter().filter_map(|&i| join.student_row(q.occ[i] as usize)).map(|r| r as i64).collect();
    overwrite_visible(&f_tok.index_select(0, &t_i64(&vis, f_tok.device())), &student.predicted_features(g), &q.kind)
}

/// The rows of Q the predictor terms average over: Q \ Q_vis; Q_mask only ("no hallucination");
/// or, per view, |Q_mask| draws from Q \ Q_vis in the full method's proportions ("swap"), each view
/// from its own stream (`view_rng(key)` of its key, [`QuerySet::view_keys`]).
pub fn loss_set(q: &QuerySet, variant: Variant, view_rng: impl Fn(u64) -> Rng) -> Vec<usize> {
    let nvis = q.nvis_rows();
    match variant {
        Variant::NoHallucination => q.rows_of(QKind::Mask),
        Variant::Swap => {
            let mut out = Vec::new();
            for (v, key) in q.view_keys() {
                let mut p: Vec<usize> = nvis.iter().copied().filter(|&i| q.view[i] == v).collect();
                let masked = q.rows_of(QKind::Mask).iter().filter(|&&i| q.view[i] == v).count();
                view_rng(key).shuffle(&mut p);
                p.truncate(masked);
                out.extend(p);
            }
            out.sort_unstable();
            out
        }
        _ => nvis,
    }
}

/// Teacher targets on the loss set.
pub struct TeacherTargets {
    /// Cosine similarities [L, K] and raw offsets [L, 3].
    pub z: Tensor,
    pub o: Tensor,
    /// The teacher predictor's features on all of Q_unobs (rows of Q_unobs in Q order), for dumps.
    pub unobs_all: Option<Tensor>,
}

/// Teacher heads on encoder features (`t.z`, `t.o`, already on V^o) for occupied queries and on the
/// teacher predictor's hallucinations for Q_unobs. The teacher predictor runs only when the loss set
/// has Q_unobs queries whose targets come from it (not with zero targets).
pub fn teacher_targets(
    teacher: &SslNet,
    t: &TeacherOut,
    q: &QuerySet,
    loss_rows: &[usize],
    cfg: &SslConfig,
    t_rng: &Rng,
    keep_all: bool,
) -> Result<TeacherTargets> {
    let dev = t.z.device();
    let loss_kind: Vec<QKind> = loss_rows.iter().map(|&i| q.kind[i]).collect();
    tch::no_grad(|| {
        let occ: Vec<i64> = loss_rows.iter().filter(|&&i| q.kind[i] != QKind::Unobs).map(|&i| q.occ[i]).collect();
        let occ = t_i64(&occ, dev);
        let (z_occ, o_occ) = (t.z.index_select(0, &occ), t.o.index_select(0, &occ));
        let lu: Vec<usize> = loss_rows.iter().copied().filter(|&i| q.kind[i] == QKind::Unobs).collect();
        if lu.is_empty() {
            return Ok(TeacherTargets { z: z_occ, o: o_occ, unobs_all: None });
        }
        if cfg.variant == Variant::ZeroTargets {
            // Q_unobs targets are uniform Softmaps and zero offsets, set by `terms`.
            let zeros = |c: i64| Tensor::zeros([lu.len() as i64, c], (Kind::Float, dev));
            return Ok(TeacherTargets {
                z: asymmetric_targets(&z_occ, &zeros(t.z.size()[1]), &loss_kind),
                o: asymmetric_targets(&o_occ, &zeros(3), &loss_kind),
                unobs_all: None,
            });
        }
        let tx0 = teacher_tokens(teacher, &t.u.feat, &t.batch, &t.centres, q, cfg.token_init);
        // [M, C_G] before proj_out.
        let tg = match &teacher.predictor {
            Some(p) => p.forward_blocks(&tx0, &q.cells, &q.centres, &q.offsets, Some(&q.keys), &mut t_rng.clone(), true)?,
            None => tx0,
        };
        let (z_un, o_un) =
            teacher.heads_on_predicted(&tg.index_select(0, &t_i64(&lu.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev)));
        let unobs_all = keep_all.then(|| {
            let rows = t_i64(&q.rows_of(QKind::Unobs).iter().map(|&i| i as i64).collect::<Vec<_>>(), dev);
            teacher.predicted_features(&tg.index_select(0, &rows))
        });
        Ok(TeacherTargets {
            z: asymmetric_targets(&z_occ, &z_un, &loss_kind),
            o: asymmetric_targets(&o_occ, &o_un, &loss_kind),
            unobs_all,
        })
    })
}

/// Offset targets δ̃ on the loss set, with a flag for rows that have one: clustering targets on
/// Q_mask (none for ground voxels); on Q_unobs the teacher predictor's offsets `t_o` (rows of the
/// loss set) — raw (the paper, §3.3), PIT-normalised per view (`unobs_offset_target: pit`), or zero
/// ("zero targets").
pub fn offset_targets(
    q: &QuerySet,
    loss_rows: &[usize],
    inst: &Instances,
    t_o: &[[f32; 3]],
    cfg: &SslConfig,
) -> (Vec<[f32; 3]>, Vec<bool>) {
    let mut tg = vec![[0f32; 3]; loss_rows.len()];
    let mut has = vec![true; loss_rows.len()];
    for (j, &i) in loss_rows.iter().enumerate() {
        if q.kind[i] != QKind::Unobs {
            let r = q.occ[i] as usize;
            tg[j] = inst.target[r];
            has[j] = inst.has_target[r];
        }
    }
    if cfg.variant == Variant::ZeroTargets {
        return (tg, has);
    }
    let unobs: Vec<usize> = (0..loss_rows.len()).filter(|&j| q.kind[loss_rows[j]] == QKind::Unobs).collect();
    let mut start = 0;
    while start < unobs.len() {
        let view = q.view[loss_rows[unobs[start]]];
        let end = start + unobs[start..].iter().take_while(|&&j| q.view[loss_rows[j]] == view).count();
        let raw: Vec<[f32; 3]> = unobs[start..end].iter().map(|&j| t_o[j]).collect();
        let t = match cfg.unobs_offset_target {
            UnobsOffsetTarget::Raw => raw,
            UnobsOffsetTarget::Pit => pit_offsets(&raw, cfg.pit_mu, cfg.pit_sigma),
        };
        for (k, &j) in unobs[start..end].iter().enumerate() {
            tg[j] = t[k];
        }
        start = end;
    }
    (tg, has)
}

/// L_sem,¬vis: the teacher's Zipf-Sinkhorn target over the loss set against the student's
/// predictions π, per voxel (`row`, the paper's Eq. sem: KL over prototypes at each q, the target
/// row of the Sinkhorn plan renormalised, mean over voxels) or as DOS' column softmap (`column`).
/// Zero targets: uniform distributions over prototypes on Q_unobs, the occupied part as configured,
/// weighted by their shares of the loss set.
pub fn sem_term(zt: &Tensor, pi: &Tensor, unobs: &[bool], cfg: &SslConfig) -> Result<Tensor> {
    let dev = pi.device();
    let form = |zt: &Tensor, pi: &Tensor| -> Result<Tensor> {
        let sk = zipf_sinkhorn(zt, cfg.tau_teacher, cfg.zipf_alpha, cfg.sinkhorn_iters)?;
        match cfg.predictor_sem_loss {
            PredictorSemLoss::Column => Ok(softmap_kl(&sk.log_target, &log_softmap(pi, cfg.tau_student)?)),
            PredictorSemLoss::Row => row_kl(&sk.log_target, pi, cfg.tau_student),
        }
    };
    if cfg.variant != Variant::ZeroTargets {
        return form(zt, pi);
    }
    let occ: Vec<i64> = (0..unobs.len()).filter(|&j| !unobs[j]).map(|j| j as i64).collect();
    let un: Vec<i64> = (0..unobs.len()).filter(|&j| unobs[j]).map(|j| j as i64).collect();
    // Shares of the loss set over every rank's rows.
    let (n_occ, n_un) = (span::count(occ.len())?, span::count(un.len())?);
    let n = (n_occ + n_un) as f64;
    let mut l = Tensor::zeros([], (Kind::Float, dev));
    if n_occ > 0 {
        let oi = t_i64(&occ, dev);
        l += form(&zt.index_select(0, &oi), &pi.index_select(0, &oi))? * (n_occ as f64 / n);
    }
    if n_un > 0 {
        let ui = t_i64(&un, dev);
        let kk = pi.size()[1];
        let uniform = Tensor::full([un.len() as i64, kk], -(kk as f64).ln(), (Kind::Float, dev));
        l += row_kl(&uniform, &pi.index_select(0, &ui), cfg.tau_student)? * (n_un as f64 / n);
    }
    Ok(l)
}

/// The predictor-level terms and the mean offset-target length on Q_unobs (m).
pub struct PredictorTerms {
    pub sem: Tensor,
    pub geo: Tensor,
    pub unobs_target_len: Option<f64>,
}

/// Student heads on the loss set against the teacher targets; `g` the student predictor's blocks'
/// output on Q ([`student_predict`]).
pub fn terms(
    student: &SslNet,
    g: &Tensor,
    q: &QuerySet,
    loss_rows: &[usize],
    targets: &TeacherTargets,
    inst: &Instances,
    cfg: &SslConfig,
) -> Result<PredictorTerms> {
    let dev = g.device();
    let g_l = g.index_select(0, &t_i64(&loss_rows.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev));
    let (pi, dg) = student.heads_on_predicted(&g_l);
    let unobs: Vec<bool> = loss_rows.iter().map(|&i| q.kind[i] == QKind::Unobs).collect();
    let (tg, has) = offset_targets(q, loss_rows, inst, &rows3(&targets.o), cfg);
    let lens: Vec<f64> =
        (0..tg.len()).filter(|&j| unobs[j]).map(|j| (tg[j].iter().map(|v| (v * v) as f64).sum::<f64>()).sqrt()).collect();
    let sel: Vec<i64> = (0..tg.len()).filter(|&j| has[j]).map(|j| j as i64).collect();
    let flat: Vec<f32> = sel.iter().flat_map(|&j| tg[j as usize]).collect();
    let geo = offset_loss(&dg.index_select(0, &t_i64(&sel, dev)), &Tensor::from_slice(&flat).to_device(dev).view([-1, 3]))?;
    Ok(PredictorTerms {
        sem: sem_term(&targets.z, &pi, &unobs, cfg)?,
        geo,
        unobs_target_len: (!lens.is_empty()).then(|| lens.iter().sum::<f64>() / lens.len() as f64),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_overwrite_and_asymmetric_targets() {
        let kind = [QKind::Vis, QKind::Mask, QKind::Unobs, QKind::Vis];
        let pred = Tensor::from_slice(&[10.0f32, 20.0, 30.0, 40.0]).view([4, 1]);
        // Student: visible tokens unchanged, predictor output elsewhere.
        let enc_vis = Tensor::from_slice(&[1.0f32, 4.0]).view([2, 1]);
        let s: Vec<f32> = Vec::try_from(&overwrite_visible(&enc_vis, &pred, &kind).view([-1])).unwrap();
        assert_eq!(s, vec![1.0, 20.0, 30.0, 4.0]);
        // Teacher: encoder on every occupied query (visible and masked), predictor only on Q_unobs.
        let enc_occ = Tensor::from_slice(&[1.0f32, 2.0, 4.0]).view([3, 1]);
        let pred_unobs = Tensor::from_slice(&[30.0f32]).view([1, 1]);
        let t: Vec<f32> = Vec::try_from(&asymmetric_targets(&enc_occ, &pred_unobs, &kind).view([-1])).unwrap();
        assert_eq!(t, vec![1.0, 2.0, 30.0, 4.0]);
    }

    fn scene() -> (QuerySet, Instances) {
        // Q: a visible, a masked (V^o row 1, target (1, 0, 0)), a masked ground voxel (row 2, no
        // target), and two unobserved queries in view 0 and one in view 1.
        let q = QuerySet {
            kind: vec![QKind::Vis, QKind::Mask, QKind::Mask, QKind::Unobs, QKind::Unobs, QKind::Unobs],
            occ: vec![0, 1, 2, -1, -1, -1],
            view: vec![0, 0, 0, 0, 0, 1],
            offsets: vec![5, 6],
            keys: vec![11, 12],
            ..Default::default()
        };
        let inst = Instances {
            target: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0; 3]],
            has_target: vec![true, true, false],
            ..Default::default()
        };
        (q, inst)
    }

    #[test]
    fn loss_sets_of_the_ablations() {
        let (q, _) = scene();
        let rng = |key: u64| Rng::new(key);
        assert_eq!(loss_set(&q, Variant::Full, rng), vec![1, 2, 3, 4, 5]);
        assert_eq!(loss_set(&q, Variant::NoHallucination, rng), vec![1, 2]);
        // Swap: view 0 has 2 masked queries → 2 of its 4 non-visible rows; view 1 none → none of its.
        let s = loss_set(&q, Variant::Swap, rng);
        assert_eq!(s.len(), 2);
        assert!(s.iter().all(|&i| q.kind[i] != QKind::Vis && q.view[i] == 0) && s.windows(2).all(|w| w[0] < w[1]));
    }

    /// Q_mask targets from clustering (none on ground); Q_unobs the teacher predictor's raw offsets
    /// (the default), or zeros with zero targets.
    #[test]
    fn offset_targets_by_kind() {
        let (q, inst) = scene();
        let rows = [1, 2, 3, 4, 5];
        let t_o = [[9.0; 3], [9.0; 3], [0.0, 3.0, 0.0], [0.0, 0.0, -2.0], [4.0, 0.0, 0.0]];
        let cfg = SslConfig::default();
        assert_eq!(cfg.unobs_offset_target, UnobsOffsetTarget::Raw);
        let (tg, has) = offset_targets(&q, &rows, &inst, &t_o, &cfg);
        assert_eq!(tg, vec![[1.0, 0.0, 0.0], [0.0; 3], [0.0, 3.0, 0.0], [0.0, 0.0, -2.0], [4.0, 0.0, 0.0]]);
        assert_eq!(has, vec![true, false, true, true, true]);
        let z = SslConfig { variant: Variant::ZeroTargets, ..Default::default() };
        let (tg, _) = offset_targets(&q, &rows, &inst, &t_o, &z);
        assert_eq!(&tg[2..], &[[0.0; 3]; 3]);
        // PIT per view: view 0's two magnitudes (3, 2) map to LogNormal quantiles at u = 0.75 and
        // 0.25, i.e. exp(1.4 ± 0.8 · 0.6745); the lone view-1 query to exp(1.4) (its direction, all
        // per-axis ranks at u = 0.5, is degenerate and not checked).
        let p = SslConfig { unobs_offset_target: UnobsOffsetTarget::Pit, ..Default::default() };
        let (tg, _) = offset_targets(&q, &rows, &inst, &t_o, &p);
        let n = |v: [f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() as f64;
        assert!((n(tg[2]) - (1.4f64 + 0.8 * 0.674_489_75).exp()).abs() < 1e-3, "{:?}", tg[2]);
        assert!((n(tg[3]) - (1.4f64 - 0.8 * 0.674_489_75).exp()).abs() < 1e-3, "{:?}", tg[3]);
    }

    /// Row form: a student whose per-voxel softmax equals the renormalised rows of the teacher's
    /// Zipf-Sinkhorn plan has zero loss; the column form of the same student does not.
    #[test]
    fn row_form_is_a_per_voxel_kl() {
        tch::manual_seed(3);
        let cfg = SslConfig::default();
        assert_eq!(cfg.predictor_sem_loss, PredictorSemLoss::Row);
        let zt = Tensor::rand([40, 16], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
        let sk = zipf_sinkhorn(&zt, cfg.tau_teacher, cfg.zipf_alpha, cfg.sinkhorn_iters).unwrap();
        let rows = &sk.log_target - sk.log_target.logsumexp([1], true);
        let pi = &rows * cfg.tau_student; // softmax(pi / τ_S) = exp(rows)
        let l = sem_term(&zt, &pi, &[false; 40], &cfg).unwrap().double_value(&[]);
        assert!(l.abs() < 1e-5, "{l}");
        let col = SslConfig { predictor_sem_loss: PredictorSemLoss::Column, ..Default::default() };
        assert!(sem_term(&zt, &pi, &[false; 40], &col).unwrap().double_value(&[]) > 1e-3);
        // A different student pays: KL > 0.
        let other = Tensor::rand([40, 16], (Kind::Float, tch::Device::Cpu));
        assert!(sem_term(&zt, &other, &[false; 40], &cfg).unwrap().double_value(&[]) > 1e-3);
    }
}
