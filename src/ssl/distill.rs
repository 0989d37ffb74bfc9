//! Distillation of a frozen pretrained PTv3 teacher into CenterPoint's sparse CNN (`ghostpoint
//! distill`, the paper's "Architectural transferability" table; issue 14). It is pretraining's own
//! step ([`crate::ssl::objective::ssl_loss`]) with two differences: the student is the CNN (read at
//! the loss cells through `ssl::cnn`, with Softmap, offset and predictor heads of the teacher's
//! sizes) and the teacher is another network, frozen (its run's EMA weights, eval mode, no update):
//!
//! 1. the teacher encodes the full view: V^o at its 0.2 m loss cells, softmap logits, offsets;
//! 2. the CNN student encodes the visible points of the same view (the teacher's block mask);
//! 3. L_sem,vis against the teacher's Zipf-Sinkhorn targets; for PointINS / GhostPoint teachers the
//!    pseudo-instances and L_geo,vis; for DOS / PointINS teachers their cross-view terms;
//! 4. with `predictor` (GhostPoint teachers): Q around the teacher's instances, the student's own
//!    predictor on its tokens, and the predictor-level terms against the asymmetric targets — the
//!    teacher encoder's on occupied cells, the frozen teacher *predictor*'s on Q_unobs.
//!
//! Every branch is on from the first step (the teacher's targets are trained already; no warm-up).
//! The paper specifies only that a frozen GhostPoint PTv3 teacher is distilled into the CNN "as DOS
//! does"; the rest is our reading, listed in docs/ARCHITECTURE.md.
use crate::error::{Error, Result};
use crate::nn::ptv3::Ptv3Config;
use crate::nn::spunet::SpUnetConfig;
use crate::ssl::config::{Method, SslConfig};
use crate::ssl::model::SslNet;
use crate::ssl::objective::{ssl_loss, StepStats, ViewInput};
use crate::ssl::schedules::{Branch, Branches};
use crate::util::rng::Rng;
use tch::{nn, Tensor};

/// The CNN student of a teacher with `model` (its input grid, loss cell and serialization orders)
/// and `ssl`: the CNN under `encoder.*` and heads of the teacher's sizes.
pub fn student(p: &nn::Path, cnn: &SpUnetConfig, model: &Ptv3Config, ssl: &SslConfig) -> Result<SslNet> {
    if cnn.in_channels != crate::data::scan::POINT_FEATS as i64 {
        return Err(Error::config(
            "student.in_channels",
            format!("{}; our points carry 5 features [x, y, z, intensity/255, Δt]", cnn.in_channels),
        ));
    }
    SslNet::build(p, model, Some(cnn), ssl, 0.0)
}

/// The branches of a distillation step: offsets for PointINS / GhostPoint teachers, the predictor
/// when asked for (it needs a teacher predictor: GhostPoint), all end to end.
pub fn branches(ssl: &SslConfig, predictor: bool) -> Branches {
    Branches {
        geo: if ssl.method == Method::Dos { Branch::Off } else { Branch::On },
        predictor: if predictor { Branch::On } else { Branch::Off },
    }
}

/// Refuse `predictor: true` for a teacher without a predictor, naming the key.
pub fn check_predictor(teacher: &SslNet, ssl: &SslConfig, predictor: bool) -> Result<()> {
    if predictor && teacher.predictor.is_none() {
        return Err(Error::config(
            "predictor",
            format!("the predictor-level terms need a GhostPoint teacher with a predictor; this one is {:?}", ssl.method),
        ));
    }
    Ok(())
}

/// One distillation step's loss and statistics (see the module comment); `teacher.frozen` must be set.
pub fn distill_loss(
    student: &SslNet,
    teacher: &SslNet,
    ssl: &SslConfig,
    views: &[ViewInput],
    predictor: bool,
    rng: &mut Rng,
    dump: bool,
) -> Result<(Tensor, StepStats)> {
    if !teacher.frozen {
        return Err(Error::runtime("distillation needs a frozen teacher (SslNet::frozen)"));
    }
    ssl_loss(student, teacher, ssl, views, branches(ssl, predictor), rng, dump)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::ptv3::config::Ptv3Mode;
    use crate::ssl::cnn::testing::{cnn, view};
    use crate::ssl::objective::encoder::top1_agreement;
    use tch::{Device, Kind};

    /// By hand: the first cell agrees (prototype 1 under both), the second not (target 0, student 2).
    #[test]
    fn top1_agreement_counts_cells_with_the_same_most_likely_prototype() {
        let t = Tensor::from_slice2(&[[0.1f32, 0.9, 0.0], [0.8, 0.1, 0.1]]).log();
        let s = Tensor::from_slice2(&[[0.0f32, 0.5, 0.2], [0.1, 0.2, 0.7]]);
        assert_eq!(top1_agreement(&t, &s), 0.5);
        assert_eq!(top1_agreement(&t, &t), 1.0);
    }

    fn small_ssl(k: usize) -> SslConfig {
        SslConfig { prototypes: k, head_hidden: 64, head_embed: 16, offset_hidden: 32, ..Default::default() }
    }

    /// A tiny GhostPoint teacher, frozen, and the CNN student, in their own stores.
    fn nets(ssl: &SslConfig, seed: i64) -> (nn::VarStore, SslNet, nn::VarStore, SslNet) {
        let model = Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 2 });
        tch::manual_seed(seed);
        let vs_t = nn::VarStore::new(Device::Cpu);
        let mut teacher = SslNet::new(&vs_t.root(), &model, ssl, 0.0).unwrap();
        teacher.frozen = true;
        let vs = nn::VarStore::new(Device::Cpu);
        let s = student(&vs.root(), &cnn(), &model, ssl).unwrap();
        (vs_t, teacher, vs, s)
    }

    fn graded(vs: &nn::VarStore, prefix: &str) -> usize {
        vs.variables()
            .into_iter()
            .filter(|(n, t)| {
                n.starts_with(prefix) && t.grad().defined() && t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0
            })
            .count()
    }

    /// Encoder level: L = L_sem,vis + λ L_geo,vis, only the student's encoder and heads get
    /// gradients, the frozen teacher none. With the predictor: the predictor-level terms join and
    /// the student's predictor learns.
    #[test]
    fn the_terms_reach_only_the_student() {
        let ssl = small_ssl(32);
        let views = [view(1500, 3), view(1500, 4)];
        for predictor in [false, true] {
            let (vs_t, teacher, vs, s) = nets(&ssl, 1);
            let (loss, st) = distill_loss(&s, &teacher, &ssl, &views, predictor, &mut Rng::new(0), false).unwrap();
            let (l, c) = (&st.losses, &st.counts);
            assert!(c.n_vis > 0 && c.n_vis < c.n_o && l.sem_vis > 0.0, "{st:?}");
            let enc_level = l.sem_vis + ssl.lambda() * l.geo_vis;
            loss.backward();
            assert!(graded(&vs, "encoder.") > 50 && graded(&vs, "sem.") > 0 && graded(&vs, "off.") > 0, "the student learns");
            assert_eq!(graded(&vs_t, ""), 0, "the frozen teacher gets no gradient");
            if predictor {
                assert!(c.q_unobs > 0 && l.sem_nvis > 0.0, "{st:?}");
                assert!((l.total - (enc_level + l.sem_nvis + ssl.lambda() * l.geo_nvis)).abs() < 1e-4, "{st:?}");
                assert!(graded(&vs, "predictor.") > 0);
            } else {
                assert!((l.total - enc_level).abs() < 1e-5 && l.sem_nvis == 0.0, "{st:?}");
                assert_eq!(graded(&vs, "predictor."), 0);
            }
        }
        let (_, mut teacher, _, s) = nets(&ssl, 1);
        teacher.frozen = false;
        assert!(distill_loss(&s, &teacher, &ssl, &views, false, &mut Rng::new(0), false).is_err(), "an EMA teacher is refused");
    }

    /// The student learns the teacher's assignments: on two fixed views, 30 AdamW steps (lr 1e-3)
    /// lower the loss and raise the top-1 agreement with the teacher's targets.
    #[test]
    fn distillation_fits_the_teachers_assignments() {
        let ssl = small_ssl(16);
        let (_vs_t, teacher, vs, s) = nets(&ssl, 2);
        let views = [view(1200, 6), view(1200, 7)];
        let mut opt = crate::train::adamw::AdamW::new(Default::default());
        let mut seen = Vec::new();
        // 60 steps: the initialisation draws from torch's global generator, which tests running
        // beside this one share, so it varies between runs. Over 8 initialisations (seeds 0–7) the
        // agreement gain after 30 steps fell below 0.1 for 3 of them (0.06–0.09); after 60 steps
        // those 3 and seed 2 gained 0.15–0.30 and their loss fell by at least 96 %.
        for _ in 0..60 {
            let (loss, st) = distill_loss(&s, &teacher, &ssl, &views, false, &mut Rng::new(0), false).unwrap();
            loss.backward();
            crate::train::kit::optimizer_step(&vs, &mut opt, 1e-3, &[], 3.0);
            seen.push((st.losses.total, st.counts.top1_agreement.unwrap()));
        }
        let (first, last) = (seen[0], seen[59]);
        assert!(last.0 < 0.8 * first.0, "loss {} → {}", first.0, last.0);
        assert!(last.1 > first.1 + 0.1, "agreement {} → {}", first.1, last.1);
    }
}
