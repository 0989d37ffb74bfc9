//! The query set Q of GhostPoint's predictor (paper §3.2, spec §6.3 steps 9–10): per view, the
//! pseudo-instances with a visible voxel, dilated by ks³ on the loss grid, every occupied voxel of the
//! dilation and a fraction of the never-occupied ones (`ssl::neighbourhood`), split into Q_vis
//! (Q ∩ V^vis), Q_mask (Q ∩ V^mask) and Q_unobs (Q \ V^o). Every query sits at its voxel centre c(q)
//! (paper tex line 197), whether visible, masked or unobserved, so that the student cannot tell masked
//! from unobserved tokens by their sub-voxel positions.
use super::encoder::Instances;
use super::join::VisJoin;
use super::{LossGrid, ViewInput};
use crate::ssl::neighbourhood::{sample_neighbourhood, NeighbourhoodConfig, QKind};
use crate::util::rng::Rng;
use rayon::prelude::*;

/// Q over all views, in view order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct QuerySet {
    /// Loss cells of Q (the view's own cell frame).
    pub cells: Vec<[i32; 3]>,
    /// Metric voxel centres c(q).
    pub centres: Vec<[f32; 3]>,
    pub kind: Vec<QKind>,
    /// V^o row of occupied queries (Q_vis, Q_mask), −1 for Q_unobs.
    pub occ: Vec<i64>,
    pub view: Vec<usize>,
    /// Cumulative |Q| after each view that has queries (strictly increasing; the predictor's batches).
    pub offsets: Vec<usize>,
    /// The random key of each of those views ([`ViewInput::key`]), one per `offsets` entry.
    pub keys: Vec<u64>,
}

impl QuerySet {
    /// Sample Q in every view, each from its own stream (`view_rng(key)` of the view's key).
    /// `t_grid`: loss cells of V^o.
    pub fn sample(
        inst: &Instances,
        t_grid: &[[i64; 3]],
        join: &VisJoin,
        views: &[ViewInput],
        grid: LossGrid,
        cfg: &NeighbourhoodConfig,
        view_rng: impl Fn(u64) -> Rng + Sync,
    ) -> QuerySet {
        // The views' neighbourhoods in parallel (each from its own stream), assembled in view order.
        let hoods: Vec<_> = inst
            .views
            .par_iter()
            .enumerate()
            .map(|(b, vi)| {
                let cells: Vec<[i32; 3]> = vi.rows.iter().map(|&i| t_grid[i].map(|x| x as i32)).collect();
                let visible: Vec<bool> = vi.rows.iter().map(|&i| join.is_visible(i)).collect();
                sample_neighbourhood(&cells, &visible, &vi.instances, cfg, &mut view_rng(views[b].key))
            })
            .collect();
        let mut q = QuerySet::default();
        for (b, (vi, n)) in inst.views.iter().zip(hoods).enumerate() {
            if n.cells.is_empty() {
                continue;
            }
            for (k, c) in n.cells.iter().enumerate() {
                q.cells.push(*c);
                q.kind.push(n.kind[k]);
                q.view.push(b);
                q.centres.push(grid.centre(c.map(|x| x as i64), views[b].origin));
                q.occ.push(match n.kind[k] {
                    QKind::Unobs => -1,
                    _ => vi.rows[n.occ[k] as usize] as i64,
                });
            }
            q.offsets.push(q.cells.len());
            q.keys.push(views[b].key);
        }
        q
    }

    /// (view, key) of every view with queries, in order.
    pub fn view_keys(&self) -> Vec<(usize, u64)> {
        let mut start = 0;
        self.offsets
            .iter()
            .zip(&self.keys)
            .map(|(&end, &key)| {
                let v = self.view[start];
                start = end;
                (v, key)
            })
            .collect()
    }

    pub fn len(&self) -> usize {
        self.kind.len()
    }

    pub fn is_empty(&self) -> bool {
        self.kind.is_empty()
    }

    pub fn count(&self, k: QKind) -> usize {
        self.kind.iter().filter(|&&x| x == k).count()
    }

    /// Rows of Q of one kind, ascending.
    pub fn rows_of(&self, k: QKind) -> Vec<usize> {
        (0..self.len()).filter(|&i| self.kind[i] == k).collect()
    }

    /// Rows of Q \ Q_vis, ascending.
    pub fn nvis_rows(&self) -> Vec<usize> {
        (0..self.len()).filter(|&i| self.kind[i] != QKind::Vis).collect()
    }

    /// Q_vis ∪ Q_mask only: what the predictor sees in the paper's "no hallucination" row.
    pub fn without_unobs(&self) -> QuerySet {
        let key_of: std::collections::HashMap<usize, u64> = self.view_keys().into_iter().collect();
        let mut q = QuerySet::default();
        let close = |q: &mut QuerySet| {
            if let Some(&v) = q.view.last() {
                q.offsets.push(q.cells.len());
                q.keys.push(key_of[&v]);
            }
        };
        for i in 0..self.len() {
            if self.kind[i] == QKind::Unobs {
                continue;
            }
            if q.view.last().is_some_and(|&v| v != self.view[i]) {
                close(&mut q);
            }
            q.cells.push(self.cells[i]);
            q.centres.push(self.centres[i]);
            q.kind.push(self.kind[i]);
            q.occ.push(self.occ[i]);
            q.view.push(self.view[i]);
        }
        close(&mut q);
        q
    }
}

#[cfg(test)]
mod tests {
    use super::super::encoder::ViewInstances;
    use super::*;
    use crate::data::transforms::ViewTransform;

    fn view(origin: [i64; 3]) -> ViewInput {
        ViewInput { points: vec![], grid: vec![], origin, visible: vec![], transform: ViewTransform::default(), boxes: vec![], key: 0 }
    }

    /// A hand-made scene of two views. View 0: instance A = cells (0,0,0) visible and (1,0,0) masked,
    /// instance B = (10,0,0) masked only (dropped by the visibility filter), and a lone occupied voxel
    /// (2,1,0) inside A's dilation. With ks = 3 and every candidate kept, Q is A's 3×3×3 dilations
    /// joined: 4 × 3 × 3 = 36 cells, of which (0,0,0) is visible, (1,0,0) and (2,1,0) masked and 33
    /// unobserved. View 1 has no instance and contributes nothing.
    #[test]
    fn two_instance_scene_by_hand() {
        let t_grid = [[0, 0, 0], [1, 0, 0], [10, 0, 0], [2, 1, 0], [50, 50, 50]];
        // Student sees V^o rows 0 (view 0) and 4 (view 1).
        let join = VisJoin::new(&[100, 101, 102, 103, 200], &[100, 200]).unwrap();
        let inst = Instances {
            views: vec![
                ViewInstances { rows: vec![0, 1, 2, 3], instances: vec![vec![0, 1], vec![2]] },
                ViewInstances { rows: vec![4], instances: vec![] },
            ],
            ..Default::default()
        };
        let views = vec![view([-20, 0, 0]), view([0, 0, 0])];
        let grid = LossGrid { voxel: 0.05, stride: 4 };
        let cfg = NeighbourhoodConfig { ks: 3, unobs_ratio: 1.0, ..Default::default() };
        let q = QuerySet::sample(&inst, &t_grid, &join, &views, grid, &cfg, |_| Rng::new(0));
        assert_eq!(q.len(), 36);
        assert_eq!((q.count(QKind::Vis), q.count(QKind::Mask), q.count(QKind::Unobs)), (1, 2, 33));
        assert_eq!(q.offsets, vec![36]);
        assert!(q.view.iter().all(|&v| v == 0));
        // Occupied queries point at their V^o rows; every query is at its voxel centre:
        // x = ((c·4 − 20) + 2) · 0.05 = 0.2 c − 0.9, y = 0.2 c + 0.1, z likewise.
        for i in 0..q.len() {
            let c = q.cells[i];
            let want = [0.2 * c[0] as f32 - 0.9, 0.2 * c[1] as f32 + 0.1, 0.2 * c[2] as f32 + 0.1];
            assert!((0..3).all(|a| (q.centres[i][a] - want[a]).abs() < 1e-5), "{:?} {:?}", q.centres[i], want);
            let want_occ = match c {
                [0, 0, 0] => 0,
                [1, 0, 0] => 1,
                [2, 1, 0] => 3,
                _ => -1,
            };
            assert_eq!(q.occ[i], want_occ, "{c:?}");
        }
        // The no-hallucination row keeps the three occupied queries.
        let o = q.without_unobs();
        assert_eq!((o.len(), o.count(QKind::Unobs), o.offsets.clone()), (3, 0, vec![3]));
        assert_eq!(o.occ, vec![0, 1, 3]);
    }
}
