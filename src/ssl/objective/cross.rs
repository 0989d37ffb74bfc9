//! DOS' and PointINS' cross-view terms (spec §1.3, §3.4, §4.1): the student on the masked view a is
//! distilled from the teacher on the other view b of the same scan. Voxels are matched by their
//! pre-augmentation position (each view's recorded transform inverted: `p_scan = A⁻¹ (p − t)`), 1-NN
//! within `ssl.cross_view_radius` (0.4 m [assumed], about two loss voxels; Sonata matches within
//! 0.32 m at 0.08 m voxels). Zipf-Sinkhorn and both softmaps run over the matched set only; offsets
//! are vectors and move between frames by `δ_a = A_a A_b⁻¹ δ_b` (jitter and crops leave frames alone).
//! GhostPoint distils within one view (teacher and student see the same view), so it has no such term.
use super::encoder::Instances;
use super::{t_i64, ViewInput};
use crate::data::transforms::ViewTransform;
use crate::error::{Error, Result};
use crate::geom::knn::nearest_within;
use crate::geom::transform::mat_vec;
use crate::ssl::config::SslConfig;
use crate::ssl::losses::offset_loss;
use crate::ssl::softmap::{log_softmap, softmap_kl, zipf_sinkhorn};
use crate::nn::span;
use tch::{Kind, Tensor};

/// Matched (student row, teacher row) pairs across the two views of each scan.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CrossMatch {
    /// Student rows (V^vis of view a).
    pub student: Vec<i64>,
    /// Teacher rows (V^o of the partner view b).
    pub teacher: Vec<i64>,
    /// View a of each match.
    pub view: Vec<usize>,
}

/// A view-frame point in the scan's frame, `A⁻¹ (p − t)`.
fn to_scan(t: &ViewTransform, inv: &[[f64; 3]; 3], p: [f32; 3]) -> [f32; 3] {
    let d = [p[0] as f64 - t.translation[0], p[1] as f64 - t.translation[1], p[2] as f64 - t.translation[2]];
    mat_vec(inv, d).map(|x| x as f32)
}

impl CrossMatch {
    /// Views 2i and 2i + 1 are the two views of scan i. `s_*` / `t_*`: batch index and position of
    /// the student's and the teacher's voxels.
    pub fn new(
        views: &[ViewInput],
        s_batch: &[i64],
        s_xyz: &[[f32; 3]],
        t_batch: &[i64],
        t_xyz: &[[f32; 3]],
        radius: f64,
    ) -> Result<CrossMatch> {
        if !views.len().is_multiple_of(2) {
            return Err(Error::runtime(format!(
                "cross-view terms need the views in pairs of the same scan, got {} views",
                views.len()
            )));
        }
        let scan_pos = |batch: &[i64], xyz: &[[f32; 3]], v: usize| -> (Vec<i64>, Vec<[f32; 3]>) {
            let tr = &views[v].transform;
            let inv = tr.inverse_linear();
            (0..batch.len()).filter(|&i| batch[i] == v as i64).map(|i| (i as i64, to_scan(tr, &inv, xyz[i]))).unzip()
        };
        let mut m = CrossMatch::default();
        for a in 0..views.len() {
            let b = a ^ 1;
            let (s_rows, s_pos) = scan_pos(s_batch, s_xyz, a);
            let (t_rows, t_pos) = scan_pos(t_batch, t_xyz, b);
            for (k, hit) in nearest_within(&t_pos, &s_pos, radius as f32).into_iter().enumerate() {
                if let Some(j) = hit {
                    m.student.push(s_rows[k]);
                    m.teacher.push(t_rows[j as usize]);
                    m.view.push(a);
                }
            }
        }
        Ok(m)
    }
}

/// L_sem,cross: Zipf-Sinkhorn on the matched teacher rows against the student's log-softmap over the
/// matched student rows (zero without matches).
pub fn sem_cross(t_z: &Tensor, s_z: &Tensor, m: &CrossMatch, cfg: &SslConfig) -> Result<Tensor> {
    let dev = s_z.device();
    if span::count(m.student.len())? == 0 {
        return Ok(Tensor::zeros([], (Kind::Float, dev)));
    }
    let sk = zipf_sinkhorn(&t_z.index_select(0, &t_i64(&m.teacher, dev)), cfg.tau_teacher, cfg.zipf_alpha, cfg.sinkhorn_iters)?;
    Ok(softmap_kl(&sk.log_target, &log_softmap(&s_z.index_select(0, &t_i64(&m.student, dev)), cfg.tau_student)?))
}

/// L_geo,cross: the student's offsets on view a against the partner's offset targets δ̃_b mapped
/// into view a's frame, over the matches whose teacher voxel has a target.
pub fn geo_cross(o_s: &Tensor, m: &CrossMatch, inst: &Instances, views: &[ViewInput]) -> Result<Tensor> {
    let dev = o_s.device();
    let maps: Vec<[[f64; 3]; 3]> = (0..views.len()).map(|a| views[a ^ 1].transform.vector_map_to(&views[a].transform)).collect();
    let (mut rows, mut tg) = (Vec::new(), Vec::new());
    for k in 0..m.student.len() {
        let t = m.teacher[k] as usize;
        if inst.has_target[t] {
            rows.push(m.student[k]);
            tg.extend(mat_vec(&maps[m.view[k]], inst.target[t].map(|x| x as f64)).map(|x| x as f32));
        }
    }
    offset_loss(&o_s.index_select(0, &t_i64(&rows, dev)), &Tensor::from_slice(&tg).to_device(dev).view([-1, 3]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(transform: ViewTransform) -> ViewInput {
        ViewInput { points: vec![], grid: vec![], origin: [0; 3], visible: vec![], transform, boxes: vec![], key: 0 }
    }

    /// Scan points (1, 0, 0) and (5, 0, 0); view 0 is the scan, view 1 rotates it by +90° about z
    /// ((x, y) → (−y, x)) and shifts it by (0, 0, 1). Matches and the mapped offset by hand.
    #[test]
    fn matches_by_scan_position_and_maps_offsets_between_frames() {
        let rot = ViewTransform { linear: [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], translation: [0.0, 0.0, 1.0] };
        let views = vec![view(ViewTransform::default()), view(rot)];
        // Teacher V^o: view 0 at the two scan points; view 1 at their images and one far voxel.
        let t_batch = [0, 0, 1, 1, 1];
        let t_xyz = [[1.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 5.0, 1.0], [0.0, 20.0, 1.0]];
        // Student V^vis: view 0 at both points; view 1 near the image of (1, 0, 0) (0.1 m off) and at
        // the image of (9, 0, 0), which nothing in view 0 matches.
        let s_batch = [0, 0, 1, 1];
        let s_xyz = [[1.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 1.1, 1.0], [0.0, 9.0, 1.0]];
        let m = CrossMatch::new(&views, &s_batch, &s_xyz, &t_batch, &t_xyz, 0.4).unwrap();
        assert_eq!(m.student, vec![0, 1, 2]);
        assert_eq!(m.teacher, vec![2, 3, 0]);
        assert_eq!(m.view, vec![0, 0, 1]);
        // δ̃ on teacher row 2 (view 1) = (0, 2, 0): +y in view 1 is +x in the scan, so in view 0 (2, 0, 0).
        let mut inst = Instances { target: vec![[0.0; 3]; 5], has_target: vec![false; 5], ..Default::default() };
        inst.target[2] = [0.0, 2.0, 0.0];
        inst.has_target[2] = true;
        let o = |row0: [f32; 3]| Tensor::from_slice(&[row0, [0.0; 3], [0.0; 3], [0.0; 3]].concat()).view([4, 3]);
        let exact = geo_cross(&o([2.0, 0.0, 0.0]), &m, &inst, &views).unwrap().double_value(&[]);
        assert!(exact.abs() < 1e-5, "{exact}");
        // The unmapped vector is 90° off: | 2 − 2 | + 1 − cos 90° = 1.
        let unmapped = geo_cross(&o([0.0, 2.0, 0.0]), &m, &inst, &views).unwrap().double_value(&[]);
        assert!((unmapped - 1.0).abs() < 1e-5, "{unmapped}");
        assert!(CrossMatch::new(&views[..1], &s_batch, &s_xyz, &t_batch, &t_xyz, 0.4).is_err());
    }
}
