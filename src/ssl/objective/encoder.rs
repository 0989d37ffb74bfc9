//! Encoder-level phases: the teacher on the full views and the student on the visible points
//! (spec §6.3 steps 3–4), the Softmap term on V^vis (step 5), PointINS' pseudo-instances and offset
//! targets on V^o (steps 6–7, per view), and the offset and box terms on V^vis (step 8).
use super::join::VisJoin;
use super::{rows3, rows3_i64, t_i64, vec_i64, LossGrid, ViewInput};
use crate::error::{Error, Result};
use crate::geom::fit::fit_box;
use crate::nn::ptv3::{PointBatch, Upcast};
use crate::ssl::cnn::{cnn_upcast, Seen};
use crate::ssl::config::SslConfig;
use crate::ssl::ground::ground_points;
use crate::ssl::heads::BoxHead;
use crate::ssl::instances::discover;
use crate::ssl::losses::{box_loss, box_target, offset_loss};
use crate::ssl::model::{SslEncoder, SslNet};
use crate::ssl::softmap::{log_softmap, softmap_kl, zipf_sinkhorn};
use crate::util::rng::Rng;
use tch::{Kind, Tensor};

/// The teacher on V^o: up-cast features, head outputs and host copies of the geometry.
pub struct TeacherOut {
    pub u: Upcast,
    /// H̃_sem(F̃) [N_o, K] cosine similarities; H̃_off(F̃) [N_o, 3] raw offsets.
    pub z: Tensor,
    pub o: Tensor,
    pub keys: Vec<i64>,
    pub batch: Vec<i64>,
    /// Mean point coordinates of each voxel (the "real coordinates" x of PointINS' targets).
    pub xyz: Vec<[f32; 3]>,
    /// Loss cells and their metric centres c(·).
    pub grid: Vec<[i64; 3]>,
    pub centres: Vec<[f32; 3]>,
    pub offsets: Vec<[f32; 3]>,
}

/// The student on V^vis.
pub struct StudentOut {
    /// F [N_vis, C] and H_sem(F) [N_vis, K].
    pub f: Tensor,
    pub z: Tensor,
    pub keys: Vec<i64>,
    pub batch: Vec<i64>,
    pub xyz: Vec<[f32; 3]>,
    pub centres: Vec<[f32; 3]>,
}

fn centres(grid: &[[i64; 3]], batch: &[i64], views: &[ViewInput], g: LossGrid) -> Vec<[f32; 3]> {
    grid.iter().zip(batch).map(|(c, &b)| g.centre(*c, views[b as usize].origin)).collect()
}

/// The encoder's features at the loss cells: PTv3's up-cast output on `batch`, or the CNN's pooled
/// hypercolumns on the `seen` points of `views`.
fn upcast(
    enc: &SslEncoder,
    batch: &PointBatch,
    views: &[ViewInput],
    g: LossGrid,
    seen: Seen,
    rng: &mut Rng,
    train: bool,
) -> Result<Upcast> {
    match enc {
        SslEncoder::Ptv3(e) => {
            e.forward(batch, rng, train)?.upcast.ok_or_else(|| Error::runtime("the encoder has no up-cast output"))
        }
        SslEncoder::Cnn(c) => cnn_upcast(c, views, g, seen, train, batch.feat.device()),
    }
}

/// Teacher encoder on the full views (no gradient): batch statistics like the student for
/// pretraining's EMA teacher, eval mode (running statistics, no drop path) for a frozen one.
pub fn encode_teacher(teacher: &SslNet, tb: &PointBatch, views: &[ViewInput], g: LossGrid, rng: &Rng) -> Result<TeacherOut> {
    tch::no_grad(|| {
        let u = upcast(&teacher.encoder, tb, views, g, Seen::All, &mut rng.clone(), !teacher.frozen)?;
        let z = teacher.sem.forward(&u.feat);
        let o = teacher.off.forward(&u.feat);
        let (batch, grid) = (vec_i64(&u.batch), rows3_i64(&u.grid));
        Ok(TeacherOut {
            keys: vec_i64(&u.key),
            xyz: rows3(&u.coord),
            centres: centres(&grid, &batch, views, g),
            offsets: rows3(&o),
            batch,
            grid,
            z,
            o,
            u,
        })
    })
}

/// Student encoder on the visible points.
pub fn encode_student(student: &SslNet, sb: &PointBatch, views: &[ViewInput], g: LossGrid, rng: &mut Rng) -> Result<StudentOut> {
    let u = upcast(&student.encoder, sb, views, g, Seen::Visible, rng, true)?;
    let z = student.sem.forward(&u.feat);
    let (batch, grid) = (vec_i64(&u.batch), rows3_i64(&u.grid));
    Ok(StudentOut { keys: vec_i64(&u.key), xyz: rows3(&u.coord), centres: centres(&grid, &batch, views, g), batch, f: u.feat, z })
}

/// L_sem,vis: Zipf-Sinkhorn target on the teacher's V^vis rows against the student's log-softmap
/// over V^vis (DOS). Returns the term and the Sinkhorn row-marginal error.
pub fn sem_vis(t_z: &Tensor, s_z: &Tensor, join: &VisJoin, cfg: &SslConfig) -> Result<(Tensor, f64)> {
    let (l, err, _) = sem_vis_target(t_z, s_z, join, cfg)?;
    Ok((l, err))
}

/// [`sem_vis`] and the target itself: `[N_vis, K]` log-probabilities of the teacher's plan.
pub fn sem_vis_target(t_z: &Tensor, s_z: &Tensor, join: &VisJoin, cfg: &SslConfig) -> Result<(Tensor, f64, Tensor)> {
    let idx = t_i64(&join.vis_to_o, s_z.device());
    let sk = zipf_sinkhorn(&t_z.index_select(0, &idx), cfg.tau_teacher, cfg.zipf_alpha, cfg.sinkhorn_iters)?;
    Ok((softmap_kl(&sk.log_target, &log_softmap(s_z, cfg.tau_student)?), sk.row_err, sk.log_target))
}

/// Fraction of V^vis cells whose most likely prototype is the same under the teacher's target
/// `[N_vis, K]` (its Zipf-Sinkhorn plan, what the KL term fits) and the student's similarities
/// `[N_vis, K]`: how far the student has come to assign cells as the teacher does.
pub fn top1_agreement(target: &Tensor, s_z: &Tensor) -> f64 {
    let same = target.argmax(1, false).eq_tensor(&s_z.argmax(1, false));
    same.to_kind(Kind::Float).mean(Kind::Float).double_value(&[])
}

/// One view's pseudo-instances: its rows of V^o and the instances as lists of positions in `rows`.
#[derive(Debug, Clone, Default)]
pub struct ViewInstances {
    pub rows: Vec<usize>,
    pub instances: Vec<Vec<usize>>,
}

/// Pseudo-instances and offset targets δ̃ on V^o (ground voxels have none).
#[derive(Debug, Clone, Default)]
pub struct Instances {
    pub views: Vec<ViewInstances>,
    pub target: Vec<[f32; 3]>,
    pub has_target: Vec<bool>,
    /// Mean PIT-remapped magnitude ‖Õ‖ over the clustered voxels (m): the LogNormal(μ, σ) prior's
    /// mean exp(μ + σ²/2) when the unit is metres (5.6 m at the paper's 1.4, 0.8).
    pub mean_pit_magnitude: Option<f64>,
    /// "+Box regression" targets per V^o row (empty when off).
    pub box_target: Vec<Option<[f32; 8]>>,
    pub n_boxes: usize,
}

/// Ground removal, PIT, clustering per view (PointINS' ODR → SCR) on the teacher's V^o.
/// Each view clusters with its own stream, `view_rng(key)` of the view's key.
pub fn discover_instances(
    t: &TeacherOut,
    views: &[ViewInput],
    cfg: &SslConfig,
    g: LossGrid,
    view_rng: impl Fn(u64) -> Rng,
) -> Instances {
    let n_views = views.len();
    let n_o = t.batch.len();
    let dev = t.u.feat.device();
    let mut out = Instances {
        target: vec![[0.0; 3]; n_o],
        has_target: vec![false; n_o],
        box_target: vec![None; if cfg.box_regression.is_some() { n_o } else { 0 }],
        ..Default::default()
    };
    let (mut pit_sum, mut pit_n) = (0f64, 0usize);
    for b in 0..n_views {
        let rows: Vec<usize> = (0..n_o).filter(|&i| t.batch[i] == b as i64).collect();
        let xyz: Vec<[f32; 3]> = rows.iter().map(|&i| t.xyz[i]).collect();
        let ground = ground_points(&xyz, &cfg.ground);
        let offs: Vec<[f32; 3]> = rows.iter().map(|&i| t.offsets[i]).collect();
        let feats = t.u.feat.index_select(0, &t_i64(&rows.iter().map(|&i| i as i64).collect::<Vec<_>>(), dev));
        let d = discover(&xyz, &feats, &offs, &ground, &cfg.cluster, cfg.pit_mu, cfg.pit_sigma, &mut view_rng(views[b].key));
        let clustered = d.has_target.iter().filter(|x| **x).count();
        if clustered > 0 {
            pit_sum += d.mean_pit_magnitude as f64 * clustered as f64;
            pit_n += clustered;
        }
        if cfg.box_regression.is_some() {
            // One box per pseudo-instance, fitted to its teacher voxel centres (+ one loss voxel).
            for ins in &d.instances {
                let pts: Vec<[f64; 3]> = ins.iter().map(|&j| xyz[j].map(|v| v as f64)).collect();
                if let Some(bx) = fit_box(&pts, g.cell()) {
                    out.n_boxes += 1;
                    for &j in ins {
                        out.box_target[rows[j]] = Some(box_target(&bx, xyz[j]));
                    }
                }
            }
        }
        for (j, &i) in rows.iter().enumerate() {
            out.target[i] = d.target[j];
            out.has_target[i] = d.has_target[j];
        }
        out.views.push(ViewInstances { rows, instances: d.instances });
    }
    out.mean_pit_magnitude = (pit_n > 0).then(|| pit_sum / pit_n as f64);
    out
}

fn norm(v: [f32; 3]) -> f64 {
    ((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) as f64).sqrt()
}

/// L_geo,vis over the non-ground visible voxels; also the mean target length ‖δ̃‖ (m).
pub fn geo_vis(o_s: &Tensor, join: &VisJoin, inst: &Instances) -> Result<(Tensor, Option<f64>)> {
    let dev = o_s.device();
    let sel: Vec<i64> =
        (0..join.vis_to_o.len()).filter(|&s| inst.has_target[join.vis_to_o[s] as usize]).map(|s| s as i64).collect();
    let tg: Vec<[f32; 3]> = sel.iter().map(|&s| inst.target[join.vis_to_o[s as usize] as usize]).collect();
    let len = (!tg.is_empty()).then(|| tg.iter().map(|v| norm(*v)).sum::<f64>() / tg.len() as f64);
    let flat: Vec<f32> = tg.into_iter().flatten().collect();
    let l = offset_loss(&o_s.index_select(0, &t_i64(&sel, dev)), &Tensor::from_slice(&flat).to_device(dev).view([-1, 3]))?;
    Ok((l, len))
}

/// "+Box regression": smooth-L1 on the student's visible voxels of fitted pseudo-instances.
pub fn box_term(head: &BoxHead, f: &Tensor, join: &VisJoin, inst: &Instances, beta: f64) -> Result<Tensor> {
    let dev = f.device();
    let sel: Vec<i64> =
        (0..join.vis_to_o.len()).filter(|&s| inst.box_target[join.vis_to_o[s] as usize].is_some()).map(|s| s as i64).collect();
    let bt: Vec<f32> =
        sel.iter().flat_map(|&s| inst.box_target[join.vis_to_o[s as usize] as usize].unwrap_or_default()).collect();
    box_loss(&head.forward(&f.index_select(0, &t_i64(&sel, dev))), &Tensor::from_slice(&bt).to_device(dev).view([-1, 8]), beta)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two visible voxels with targets (3, 4, 0) and (0, 0, 2), one ground voxel without, one masked:
    /// the term averages over the two, and the mean target length is (5 + 2) / 2 by hand.
    #[test]
    fn geo_vis_averages_over_visible_voxels_with_targets() {
        let join = VisJoin::new(&[1, 2, 3, 4], &[1, 2, 4]).unwrap();
        let inst = Instances {
            target: vec![[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [9.0, 9.0, 9.0], [0.0, 0.0, 2.0]],
            has_target: vec![true, false, true, true],
            ..Default::default()
        };
        // Student offsets: exact on the first voxel, the opposite direction at the same length on the last.
        let o = Tensor::from_slice(&[3.0f32, 4.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, -2.0]).view([3, 3]);
        let (l, len) = geo_vis(&o, &join, &inst).unwrap();
        // ℓ = 0 for the first; | 2 − 2 | + 1 − (−1) = 2 for the last: mean 1 (cos carries ε = 1e-6).
        assert!((l.double_value(&[]) - 1.0).abs() < 1e-5, "{}", l.double_value(&[]));
        assert!((len.unwrap() - 3.5).abs() < 1e-9);
    }
}
