//! What the paper can only show in pictures (Fig. 1), measured against the synthetic world's
//! ground-truth boxes (a diagnostic: the boxes never reach the losses): the share of Q_unobs inside
//! boxes, and how far the centroid of an object's visible returns and the centroid of its
//! pseudo-instance plus hallucinated voxels lie from the box centre.
use super::encoder::Instances;
use super::query::QuerySet;
use super::{LossGrid, ViewInput};
use crate::geom::hash::{FxHashMap, FxHashSet};
use crate::records::pretrain::Quality;
use crate::ssl::neighbourhood::QKind;
use rayon::prelude::*;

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
    if views.iter().all(|v| v.boxes.is_empty()) {
        return Quality::default();
    }
    // Every containment test below is behind a bounding-sphere pre-filter (exact: a point in a box
    // is within its half-diagonal of the centre), its candidates taken from (x, y) bins of the view's
    // points and queries, and the dilation test behind the instance's cell bounds; boxes run in
    // parallel. The result equals the brute-force definition's (tested).
    let radius =
        |b: &crate::geom::boxes::Box3d| 0.5 * (b.size[0] * b.size[0] + b.size[1] * b.size[1] + b.size[2] * b.size[2]).sqrt();
    let radii: Vec<Vec<f64>> = views.iter().map(|v| v.boxes.iter().map(radius).collect()).collect();
    let unobs = q.count(QKind::Unobs);
    if unobs == 0 {
        return Quality::default();
    }
    let per_view: Vec<ViewIndex> = views
        .iter()
        .enumerate()
        .map(|(b, v)| ViewIndex::new(v, &inst.views[b], t_xyz, q, b, grid))
        .collect();
    // Q_unobs inside any box of its view.
    let mut inside = 0usize;
    for ((v, vx), radii) in views.iter().zip(&per_view).zip(&radii) {
        let mut hit = vec![false; vx.unobs.len()];
        for (bx, &rad) in v.boxes.iter().zip(radii) {
            let (lo, hi) = ([bx.center[0] - rad, bx.center[1] - rad], [bx.center[0] + rad, bx.center[1] + rad]);
            for i in vx.unobs_bins.within(lo, hi) {
                let c = vx.unobs[i].0;
                hit[i] = hit[i] || near_box(bx, rad, [c[0] as f64, c[1] as f64, c[2] as f64]);
            }
        }
        inside += hit.iter().filter(|&&h| h).count();
    }
    let r = (ks / 2) as i64;
    // One (view, box) pair a task; the sums below run in the sequential order.
    let pairs: Vec<(usize, usize)> =
        views.iter().enumerate().flat_map(|(b, v)| (0..v.boxes.len()).map(move |j| (b, j))).collect();
    let errs: Vec<Option<(f64, f64)>> = pairs
        .par_iter()
        .map(|&(b, j)| {
            let (rows, instances) = (&inst.views[b].rows, &inst.views[b].instances);
            centroid_errors(&views[b].boxes[j], radii[b][j], &per_view[b], rows, instances, t_xyz, t_grid, r)
        })
        .collect();
    let (mut n, mut e_vis, mut e_hal) = (0usize, 0f64, 0f64);
    for (ev, eh) in errs.into_iter().flatten() {
        e_vis += ev;
        e_hal += eh;
        n += 1;
    }
    Quality {
        unobs_in_box: Some(inside as f64 / unobs as f64),
        objects: Some(n),
        visible_centroid_err: (n > 0).then(|| e_vis / n as f64),
        halluc_centroid_err: (n > 0).then(|| e_hal / n as f64),
        instance_purity: None,
    }
}

/// Side of the square bins a view's points and Q_unobs centres are sorted into (m), and of the bins
/// of its Q_unobs cells (loss cells).
const METRIC_BIN: f64 = 2.0;
const CELL_BIN: f64 = 10.0;

/// Indices of a view's items binned by (x, y) on squares of side `side`, for queries by a
/// rectangle (a pre-filter: the caller tests each candidate exactly).
struct Bins {
    side: f64,
    map: FxHashMap<(i64, i64), Vec<u32>>,
}

impl Bins {
    fn new(xy: impl Iterator<Item = [f64; 2]>, side: f64) -> Bins {
        let mut b = Bins { side, map: FxHashMap::default() };
        for (i, p) in xy.enumerate() {
            let key = b.bin_of(p);
            b.map.entry(key).or_default().push(i as u32);
        }
        b
    }

    fn bin_of(&self, p: [f64; 2]) -> (i64, i64) {
        ((p[0] / self.side).floor() as i64, (p[1] / self.side).floor() as i64)
    }

    /// Ascending indices of the items in the bins that meet the rectangle [lo, hi] of (x, y).
    fn within(&self, lo: [f64; 2], hi: [f64; 2]) -> Vec<usize> {
        let (a, b) = (self.bin_of(lo), self.bin_of(hi));
        let mut out = Vec::new();
        for i in a.0..=b.0 {
            for j in a.1..=b.1 {
                if let Some(v) = self.map.get(&(i, j)) {
                    out.extend(v.iter().map(|&k| k as usize));
                }
            }
        }
        out.sort_unstable();
        out
    }
}

/// What every box of a view is measured against: its points (binned), its Q_unobs centres (binned)
/// and their loss-level cells (binned), and each pseudo-instance's bounds.
struct ViewIndex {
    pts: Vec<[f64; 3]>,
    pt_bins: Bins,
    unobs: Vec<([f32; 3], [i64; 3])>,
    unobs_bins: Bins,
    unobs_cell_bins: Bins,
    /// (min, max) of each instance's voxel centres.
    inst_bounds: Vec<([f64; 3], [f64; 3])>,
}

impl ViewIndex {
    fn new(
        v: &ViewInput,
        vi: &super::encoder::ViewInstances,
        t_xyz: &[[f32; 3]],
        q: &QuerySet,
        b: usize,
        grid: LossGrid,
    ) -> ViewIndex {
        let pts: Vec<[f64; 3]> = v.points.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect();
        let unobs: Vec<([f32; 3], [i64; 3])> = (0..q.len())
            .filter(|&i| q.view[i] == b && q.kind[i] == QKind::Unobs)
            .map(|i| (q.centres[i], grid.cell_of(q.centres[i], v.origin)))
            .collect();
        let inst_bounds = vi
            .instances
            .iter()
            .map(|ins| {
                let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
                for &j in ins {
                    let x = t_xyz[vi.rows[j]];
                    for a in 0..3 {
                        lo[a] = lo[a].min(x[a] as f64);
                        hi[a] = hi[a].max(x[a] as f64);
                    }
                }
                (lo, hi)
            })
            .collect();
        ViewIndex {
            pt_bins: Bins::new(pts.iter().map(|p| [p[0], p[1]]), METRIC_BIN),
            unobs_bins: Bins::new(unobs.iter().map(|(c, _)| [c[0] as f64, c[1] as f64]), METRIC_BIN),
            unobs_cell_bins: Bins::new(unobs.iter().map(|(_, g)| [g[0] as f64, g[1] as f64]), CELL_BIN),
            pts,
            unobs,
            inst_bounds,
        }
    }
}

/// Is `p` in the box, behind the exact pre-filter of the cube of half-side `r` (the box's
/// half-diagonal) around its centre.
fn near_box(b: &crate::geom::boxes::Box3d, r: f64, p: [f64; 3]) -> bool {
    (p[0] - b.center[0]).abs() <= r && (p[1] - b.center[1]).abs() <= r && (p[2] - b.center[2]).abs() <= r && b.contains(p)
}

/// The cube dilation (half-width `r`) of `cells` as a dense mask over `[lo, hi]` (the cells'
/// bounds grown by r), with its dims; None above 2^24 cells.
#[allow(clippy::type_complexity)]
fn dilation_mask(cells: &FxHashSet<[i64; 3]>, r: i64, lo: [i64; 3], hi: [i64; 3]) -> Option<([usize; 3], Vec<bool>)> {
    let dims = [(hi[0] - lo[0] + 1) as usize, (hi[1] - lo[1] + 1) as usize, (hi[2] - lo[2] + 1) as usize];
    let vol = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
    if vol > 1 << 24 {
        return None;
    }
    let mut m = vec![false; vol];
    let w = (2 * r + 1) as usize;
    for c in cells {
        // The seed's z run of 2r + 1 cells in each of its (2r + 1)² columns.
        let z0 = (c[2] - r - lo[2]) as usize;
        for dx in -r..=r {
            for dy in -r..=r {
                let row = (((c[0] + dx - lo[0]) as usize) * dims[1] + (c[1] + dy - lo[1]) as usize) * dims[2];
                m[row + z0..row + z0 + w].iter_mut().for_each(|e| *e = true);
            }
        }
    }
    Some((dims, m))
}

/// One box's (visible centroid error, hallucinated centroid error) in metres, or None when the box
/// has fewer than 5 returns or no pseudo-instance voxel. `rad` the box's half-diagonal, `r` the
/// dilation half-width in loss cells.
#[allow(clippy::too_many_arguments)]
fn centroid_errors(
    bx: &crate::geom::boxes::Box3d,
    rad: f64,
    vx: &ViewIndex,
    rows: &[usize],
    instances: &[Vec<usize>],
    t_xyz: &[[f32; 3]],
    t_grid: &[[i64; 3]],
    r: i64,
) -> Option<(f64, f64)> {
    let (lo, hi) = ([bx.center[0] - rad, bx.center[1] - rad], [bx.center[0] + rad, bx.center[1] + rad]);
    // The object's observed returns (all of the view's points: the LiDAR's visible surface).
    let pts: Vec<[f64; 3]> =
        vx.pt_bins.within(lo, hi).into_iter().map(|i| vx.pts[i]).filter(|p| near_box(bx, rad, *p)).collect();
    if pts.len() < 5 {
        return None;
    }
    // The pseudo-instance with most voxels in the box (the last of equal counts); instances whose
    // bounds miss the box's cube count 0.
    let meets = |(a, b): &([f64; 3], [f64; 3])| (0..3).all(|k| a[k] <= bx.center[k] + rad && b[k] >= bx.center[k] - rad);
    let (hits, ins) = instances
        .iter()
        .zip(&vx.inst_bounds)
        .map(|(ins, bounds)| {
            let c = if meets(bounds) {
                ins.iter()
                    .filter(|&&j| {
                        let x = t_xyz[rows[j]];
                        near_box(bx, rad, [x[0] as f64, x[1] as f64, x[2] as f64])
                    })
                    .count()
            } else {
                0
            };
            (c, ins)
        })
        .max_by_key(|(c, _)| *c)?;
    if hits == 0 {
        return None;
    }
    let cells: FxHashSet<[i64; 3]> = ins.iter().map(|&j| t_grid[rows[j]]).collect();
    let (mut clo, mut chi) = ([i64::MAX; 3], [i64::MIN; 3]);
    for c in &cells {
        for a in 0..3 {
            clo[a] = clo[a].min(c[a] - r);
            chi[a] = chi[a].max(c[a] + r);
        }
    }
    // Q_unobs cell of this view within the dilation of the instance: a dense mask over the dilated
    // bounds, or (above 2^24 cells) the (2r+1)³ lookups in the cell set.
    let mask = dilation_mask(&cells, r, clo, chi);
    let near = |g: &[i64; 3]| -> bool {
        if !(0..3).all(|a| (clo[a]..=chi[a]).contains(&g[a])) {
            return false;
        }
        match &mask {
            Some((dims, m)) => {
                let i = [(g[0] - clo[0]) as usize, (g[1] - clo[1]) as usize, (g[2] - clo[2]) as usize];
                m[(i[0] * dims[1] + i[1]) * dims[2] + i[2]]
            }
            None => (-r..=r)
                .any(|dx| (-r..=r).any(|dy| (-r..=r).any(|dz| cells.contains(&[g[0] + dx, g[1] + dy, g[2] + dz])))),
        }
    };
    let mut acc = [0f64; 2];
    let mut m = 0usize;
    for &j in ins {
        let x = t_xyz[rows[j]];
        acc[0] += x[0] as f64;
        acc[1] += x[1] as f64;
        m += 1;
    }
    // Candidates: the Q_unobs cells binned within the dilated instance's cell bounds.
    for i in vx.unobs_cell_bins.within([clo[0] as f64, clo[1] as f64], [chi[0] as f64, chi[1] as f64]) {
        let (c, g) = &vx.unobs[i];
        if near(g) {
            acc[0] += c[0] as f64;
            acc[1] += c[1] as f64;
            m += 1;
        }
    }
    let vc = pts.iter().fold([0f64; 2], |a, p| [a[0] + p[0], a[1] + p[1]]);
    let vc = [vc[0] / pts.len() as f64, vc[1] / pts.len() as f64];
    let hc = [acc[0] / m as f64, acc[1] / m as f64];
    Some((
        ((vc[0] - bx.center[0]).powi(2) + (vc[1] - bx.center[1]).powi(2)).sqrt(),
        ((hc[0] - bx.center[0]).powi(2) + (hc[1] - bx.center[1]).powi(2)).sqrt(),
    ))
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

    /// The measure from its definition, by brute force: every point, voxel and query tested
    /// against every box, the dilation as a Chebyshev distance to every instance cell; sums in point,
    /// member and query order (the order the measure sums in), so the two agree bit for bit.
    fn measure_brute(
        views: &[ViewInput],
        inst: &Instances,
        t_xyz: &[[f32; 3]],
        t_grid: &[[i64; 3]],
        q: &QuerySet,
        ks: usize,
        grid: LossGrid,
    ) -> Quality {
        let f64s = |p: [f32; 3]| [p[0] as f64, p[1] as f64, p[2] as f64];
        let unobs: Vec<usize> = (0..q.len()).filter(|&i| q.kind[i] == QKind::Unobs).collect();
        if views.iter().all(|v| v.boxes.is_empty()) || unobs.is_empty() {
            return Quality::default();
        }
        let inside =
            unobs.iter().filter(|&&i| views[q.view[i]].boxes.iter().any(|b| b.contains(f64s(q.centres[i])))).count();
        let r = (ks / 2) as i64;
        let (mut n, mut e_vis, mut e_hal) = (0usize, 0f64, 0f64);
        for (b, v) in views.iter().enumerate() {
            let (rows, instances) = (&inst.views[b].rows, &inst.views[b].instances);
            for bx in &v.boxes {
                let pts: Vec<[f64; 3]> =
                    v.points.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).filter(|p| bx.contains(*p)).collect();
                if pts.len() < 5 {
                    continue;
                }
                let counts: Vec<usize> =
                    instances.iter().map(|ins| ins.iter().filter(|&&j| bx.contains(f64s(t_xyz[rows[j]]))).count()).collect();
                // The last instance of the largest count (what `max_by_key` returns).
                let Some(best) = (0..counts.len()).max_by_key(|&i| (counts[i], i)) else { continue };
                if counts[best] == 0 {
                    continue;
                }
                let ins = &instances[best];
                let mut xy: Vec<[f64; 2]> = ins.iter().map(|&j| [t_xyz[rows[j]][0] as f64, t_xyz[rows[j]][1] as f64]).collect();
                for &i in unobs.iter().filter(|&&i| q.view[i] == b) {
                    let g = grid.cell_of(q.centres[i], v.origin);
                    let dilated = ins.iter().any(|&j| (0..3).all(|a| (g[a] - t_grid[rows[j]][a]).abs() <= r));
                    if dilated {
                        xy.push([q.centres[i][0] as f64, q.centres[i][1] as f64]);
                    }
                }
                let mean = |v: &[[f64; 2]]| {
                    let s = v.iter().fold([0f64; 2], |a, p| [a[0] + p[0], a[1] + p[1]]);
                    [s[0] / v.len() as f64, s[1] / v.len() as f64]
                };
                let vc = mean(&pts.iter().map(|p| [p[0], p[1]]).collect::<Vec<_>>());
                let hc = mean(&xy);
                e_vis += ((vc[0] - bx.center[0]).powi(2) + (vc[1] - bx.center[1]).powi(2)).sqrt();
                e_hal += ((hc[0] - bx.center[0]).powi(2) + (hc[1] - bx.center[1]).powi(2)).sqrt();
                n += 1;
            }
        }
        Quality {
            unobs_in_box: Some(inside as f64 / unobs.len() as f64),
            objects: Some(n),
            visible_centroid_err: (n > 0).then(|| e_vis / n as f64),
            halluc_centroid_err: (n > 0).then(|| e_hal / n as f64),
            instance_purity: None,
        }
    }

    /// A random scene of 3 views with rotated boxes, returns in and around them, pseudo-instances of
    /// voxels near boxes, and queries of every kind around them: the binned, parallel measure equals
    /// the brute-force definition bit for bit (the sums run in the same order).
    #[test]
    fn binned_measure_equals_the_brute_force_definition() {
        let mut rng = crate::util::rng::Rng::new(9);
        let grid = LossGrid { voxel: 0.05, stride: 4 };
        let (mut views, mut t_xyz, mut inst_views) = (Vec::new(), Vec::new(), Vec::new());
        let mut q = QuerySet::default();
        for b in 0..3 {
            let boxes: Vec<Box3d> = (0..25)
                .map(|_| {
                    let c = [rng.range(-40.0, 40.0), rng.range(-40.0, 40.0), rng.range(-1.0, 1.0)];
                    Box3d::new(c, [rng.range(0.5, 6.0), rng.range(0.5, 3.0), rng.range(1.0, 3.0)], rng.range(-3.1, 3.1))
                })
                .collect();
            let mut points = Vec::new();
            for _ in 0..6000 {
                let p = if rng.range(0.0, 1.0) < 0.5 {
                    let bx = &boxes[(rng.range(0.0, 25.0) as usize).min(24)];
                    [bx.center[0] + rng.range(-3.0, 3.0), bx.center[1] + rng.range(-3.0, 3.0), bx.center[2] + rng.range(-1.5, 1.5)]
                } else {
                    [rng.range(-45.0, 45.0), rng.range(-45.0, 45.0), rng.range(-2.0, 2.0)]
                };
                points.push([p[0] as f32, p[1] as f32, p[2] as f32, 0.0, 0.0]);
            }
            // Pseudo-instances: voxels of the returns near 12 of the boxes.
            let (mut rows, mut instances) = (Vec::new(), Vec::new());
            for bx in boxes.iter().take(12) {
                let mut members = Vec::new();
                for p in points.iter().filter(|p| (p[0] as f64 - bx.center[0]).abs() < 2.0 && (p[1] as f64 - bx.center[1]).abs() < 2.0) {
                    members.push(rows.len());
                    rows.push(t_xyz.len());
                    t_xyz.push([p[0], p[1], p[2]]);
                }
                instances.push(members);
            }
            inst_views.push(ViewInstances { rows, instances });
            for _ in 0..1500 {
                let bx = &boxes[(rng.range(0.0, 25.0) as usize).min(24)];
                let c = [bx.center[0] + rng.range(-4.0, 4.0), bx.center[1] + rng.range(-4.0, 4.0), bx.center[2] + rng.range(-1.0, 1.0)];
                q.centres.push([c[0] as f32, c[1] as f32, c[2] as f32]);
                let u = rng.range(0.0, 1.0);
                q.kind.push(if u < 0.8 { QKind::Unobs } else if u < 0.9 { QKind::Mask } else { QKind::Vis });
                q.view.push(b);
            }
            views.push(ViewInput {
                points,
                grid: vec![],
                origin: [0; 3],
                visible: vec![],
                transform: ViewTransform::default(),
                boxes,
                key: b as u64,
            });
        }
        let t_grid: Vec<[i64; 3]> = t_xyz.iter().map(|p| grid.cell_of(*p, [0; 3])).collect();
        let inst = Instances { views: inst_views, ..Default::default() };
        for ks in [3, 5] {
            let want = measure_brute(&views, &inst, &t_xyz, &t_grid, &q, ks, grid);
            assert!(want.objects.unwrap_or(0) > 10 && want.unobs_in_box.unwrap_or(0.0) > 0.05, "scene too thin: {want:?}");
            assert_eq!(measure(&views, &inst, &t_xyz, &t_grid, &q, ks, grid), want);
        }
    }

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
