//! What the paper can only show in pictures (Fig. 1), measured against the synthetic world's
//! ground-truth boxes (a diagnostic: the boxes never reach the losses): the share of Q_unobs inside
//! boxes, and how far the centroid of an object's visible returns and the centroid of its
//! pseudo-instance plus hallucinated voxels lie from the box centre.
use super::encoder::Instances;
use super::query::QuerySet;
use super::{LossGrid, ViewInput};
use crate::records::pretrain::Quality;
use crate::ssl::neighbourhood::QKind;

/// Hallucination quality of one step (see [`Quality`]); every field None without ground-truth
/// boxes or without Q_unobs.
pub fn measure(
    views: &[ViewInput],
    inst: &Instances,
    t_xyz: &[[f32; 3]],
    t_grid: &[[i64; 3]],
    q: &QuerySet,
    ks: usize,
    grid: LossGrid,
) -> Quality {
    let (q_centres, q_kind, q_view) = (&q.centres, &q.kind, &q.view);
    if views.iter().all(|v| v.boxes.is_empty()) {
        return Quality::default();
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
        return Quality::default();
    }
    let r = (ks / 2) as i64;
    let (mut n, mut e_vis, mut e_hal) = (0usize, 0f64, 0f64);
    for (b, v) in views.iter().enumerate() {
        let (rows, instances) = (&inst.views[b].rows, &inst.views[b].instances);
        // The view's Q_unobs centres and their loss-level cells.
        let unobs_b: Vec<([f32; 3], [i64; 3])> = q_centres
            .iter()
            .enumerate()
            .filter(|&(i, _)| q_view[i] == b && q_kind[i] == QKind::Unobs)
            .map(|(_, c)| (*c, grid.cell_of(*c, v.origin)))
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
    Quality {
        unobs_in_box: Some(inside as f64 / unobs as f64),
        objects: Some(n),
        visible_centroid_err: (n > 0).then(|| e_vis / n as f64),
        halluc_centroid_err: (n > 0).then(|| e_hal / n as f64),
        instance_purity: None,
    }
}

/// Voxel-weighted purity of the pseudo-instances against the views' ground-truth boxes (None without
/// boxes or without instances): each instance counts the voxels inside its best box.
pub fn instance_purity(views: &[ViewInput], inst: &Instances, t_xyz: &[[f32; 3]]) -> Option<f64> {
    let (mut pure, mut all) = (0usize, 0usize);
    for (v, vi) in views.iter().zip(&inst.views) {
        if v.boxes.is_empty() {
            continue;
        }
        for ins in &vi.instances {
            let best = v
                .boxes
                .iter()
                .map(|b| ins.iter().filter(|&&j| b.contains(t_xyz[vi.rows[j]].map(|x| x as f64))).count())
                .max()
                .unwrap_or(0);
            pure += best;
            all += ins.len();
        }
    }
    (all > 0).then(|| pure as f64 / all as f64)
}

#[cfg(test)]
mod tests {
    use super::super::encoder::ViewInstances;
    use super::*;
    use crate::data::transforms::ViewTransform;
    use crate::geom::boxes::Box3d;

    /// One box centred at (10, 0, 0) of 4 × 2 × 2 m; the object's returns at x = 9.0 … 10.0 (centroid
    /// 9.5: 0.5 m short of the centre); its pseudo-instance has voxels at x = 9.1, 9.5, 9.9; Q_unobs
    /// has one query inside the box next to the instance (x = 10.1) and one far outside. By hand:
    /// Q_unobs in boxes 1/2, visible centroid error 0.5 m, with the hallucinated voxel
    /// (9.1 + 9.5 + 9.9 + 10.1) / 4 = 9.65 → 0.35 m.
    #[test]
    fn centroid_errors_and_share_in_boxes_by_hand() {
        let points: Vec<[f32; 5]> = (0..=10).map(|i| [9.0 + 0.1 * i as f32, 0.0, 0.0, 0.0, 0.0]).collect();
        let views = vec![ViewInput {
            points,
            grid: vec![],
            origin: [0; 3],
            visible: vec![],
            transform: ViewTransform::default(),
            boxes: vec![Box3d::new([10.0, 0.0, 0.0], [4.0, 2.0, 2.0], 0.0)],
            key: 0,
        }];
        let grid = LossGrid { voxel: 0.05, stride: 4 };
        let t_xyz = [[9.1, 0.0, 0.0], [9.5, 0.0, 0.0], [9.9, 0.0, 0.0]];
        let t_grid: Vec<[i64; 3]> = t_xyz.iter().map(|p| grid.cell_of(*p, [0; 3])).collect();
        let inst = Instances {
            views: vec![ViewInstances { rows: vec![0, 1, 2], instances: vec![vec![0, 1, 2]] }],
            ..Default::default()
        };
        let q = QuerySet {
            centres: vec![[9.5, 0.0, 0.0], [10.1, 0.0, 0.0], [20.0, 0.0, 0.0]],
            kind: vec![QKind::Vis, QKind::Unobs, QKind::Unobs],
            view: vec![0, 0, 0],
            ..Default::default()
        };
        let m = measure(&views, &inst, &t_xyz, &t_grid, &q, 5, grid);
        assert_eq!((m.unobs_in_box, m.objects), (Some(0.5), Some(1)));
        assert!((m.visible_centroid_err.unwrap() - 0.5).abs() < 1e-5, "{m:?}");
        assert!((m.halluc_centroid_err.unwrap() - 0.35).abs() < 1e-5, "{m:?}");
        // Purity: all three instance voxels lie in the box; a second instance of two voxels outside halves it.
        assert_eq!(instance_purity(&views, &inst, &t_xyz), Some(1.0));
        let two = Instances {
            views: vec![ViewInstances { rows: vec![0, 1, 2, 3, 4], instances: vec![vec![0, 1, 2], vec![3, 4]] }],
            ..Default::default()
        };
        let xyz5 = [t_xyz[0], t_xyz[1], t_xyz[2], [30.0, 0.0, 0.0], [30.2, 0.0, 0.0]];
        assert_eq!(instance_purity(&views, &two, &xyz5), Some(3.0 / 5.0));
        // Without boxes nothing is measured.
        let none = vec![ViewInput { boxes: vec![], ..views[0].clone() }];
        assert_eq!(measure(&none, &inst, &t_xyz, &t_grid, &q, 5, grid), Quality::default());
        assert_eq!(instance_purity(&none, &inst, &t_xyz), None);
    }
}
