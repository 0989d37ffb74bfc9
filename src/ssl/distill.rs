//! Distillation of a frozen pretrained PTv3 teacher into CenterPoint's sparse CNN (`ghostpoint
//! distill`, the paper's "Architectural transferability" table; issue 14):
//!
//! 1. the teacher (its pretraining run's EMA network: encoder + Softmap and offset heads, eval mode,
//!    no gradient) encodes the full view: V^o at its loss cells (0.2 m), softmap logits, offsets;
//! 2. PointINS' pseudo-instances and offset targets on V^o, from the teacher alone;
//! 3. the CNN student encodes the *visible* points of the same view (the teacher's block mask);
//! 4. its features at the teacher's 0.2 m cells are the pooled hypercolumns of `ssl::cnn` (the
//!    matching rule between the CNN's anisotropic, strided grids and the loss cells);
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
use crate::nn::spunet::{SpUnet, SpUnetConfig};
pub use crate::records::distill::DistillStats;
use crate::ssl::cnn::{cnn_upcast, hypercolumn_channels, Seen};
use crate::ssl::config::{Method, SslConfig};
use crate::ssl::heads::{OffsetHead, SoftmapHead};
use crate::ssl::model::SslNet;
use crate::ssl::objective::encoder::{discover_instances, encode_teacher_mode, geo_vis, sem_vis_target, TeacherOut};
use crate::ssl::objective::join::VisJoin;
use crate::ssl::objective::ViewInput;
use crate::util::progress::timed;
use crate::util::rng::Rng;
use tch::{nn, Tensor};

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
        let channels = hypercolumn_channels(cnn);
        Ok(CnnStudent {
            cnn: SpUnet::new(&(p / "cnn"), cnn)?,
            sem: SoftmapHead::new(&(p / "sem"), channels, ssl.head_hidden as i64, ssl.head_embed as i64, ssl.prototypes as i64),
            off: OffsetHead::new(&(p / "off"), channels, ssl.offset_hidden as i64),
            channels,
        })
    }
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
    let u = cnn_upcast(&student.cnn, views, grid, Seen::Visible, true, dev)?;
    let (f, keys) = (u.feat, crate::ssl::objective::vec_i64(&u.key));
    st.student_ms = t0.ms();
    let join = VisJoin::new(&t.keys, &keys)?;
    let z = student.sem.forward(&f);
    let (sem, err, target) = sem_vis_target(&t.z, &z, &join, ssl);
    st.sinkhorn_err = err;
    st.top1_agreement = top1_agreement(&target, &z);
    (st.n_o, st.n_vis) = (t.keys.len(), keys.len());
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

/// Fraction of V^vis cells whose most likely prototype is the same under the teacher's target
/// `[N_vis, K]` (its Zipf-Sinkhorn plan, what the KL term fits) and the student's similarities
/// `[N_vis, K]`: how far the CNN has come to assign cells as the teacher does.
pub fn top1_agreement(target: &Tensor, s_z: &Tensor) -> f64 {
    let same = target.argmax(1, false).eq_tensor(&s_z.argmax(1, false));
    same.to_kind(tch::Kind::Float).mean(tch::Kind::Float).double_value(&[])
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
    use crate::nn::ptv3::Ptv3Config;
    use crate::ssl::cnn::testing::{cnn, view};
    use crate::ssl::cnn::{Hypercolumns, Seen};
    use tch::{Device, Kind};

    /// By hand: the first cell agrees (prototype 1 under both), the second not (target 0, student 2).
    #[test]
    fn top1_agreement_counts_cells_with_the_same_most_likely_prototype() {
        let t = Tensor::from_slice2(&[[0.1f32, 0.9, 0.0], [0.8, 0.1, 0.1]]).log();
        let s = Tensor::from_slice2(&[[0.0f32, 0.5, 0.2], [0.1, 0.2, 0.7]]);
        assert_eq!(top1_agreement(&t, &s), 0.5);
        assert_eq!(top1_agreement(&t, &t), 1.0);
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
        let err = Hypercolumns::of_views(
            &[ViewInput { visible: vec![false; 1500], ..view(1500, 5) }],
            &cnn(),
            teacher.grid,
            Seen::Visible,
        )
        .unwrap_err();
        assert!(err.to_string().contains("point_cloud_range"), "{err}");
    }

    /// The student learns the teacher's assignments: on two fixed views, 30 AdamW steps (lr 1e-3)
    /// lower the loss and raise the top-1 agreement with the teacher's prototypes.
    #[test]
    fn distillation_fits_the_teachers_assignments() {
        let ssl = SslConfig { prototypes: 16, head_hidden: 64, head_embed: 16, offset_hidden: 32, ..Default::default() };
        let model = Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 2 });
        tch::manual_seed(2);
        let vs_t = nn::VarStore::new(Device::Cpu);
        let teacher = SslNet::new(&vs_t.root(), &model, &ssl, 0.0).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let student = CnnStudent::new(&vs.root(), &cnn(), &ssl).unwrap();
        let views = [view(1200, 6), view(1200, 7)];
        let mut opt = crate::train::adamw::AdamW::new(Default::default());
        let mut first = None;
        let mut last = DistillStats::default();
        for _ in 0..30 {
            let (loss, st) = distill_loss(&student, &teacher, &ssl, &views, &mut Rng::new(0)).unwrap();
            loss.backward();
            crate::train::kit::optimizer_step(&vs, &mut opt, 1e-3, &[], 3.0);
            first.get_or_insert(st.clone());
            last = st;
        }
        let first = first.unwrap();
        assert!(last.total < 0.8 * first.total, "loss {} → {}", first.total, last.total);
        assert!(last.top1_agreement > first.top1_agreement + 0.1, "agreement {} → {}", first.top1_agreement, last.top1_agreement);
    }
}
