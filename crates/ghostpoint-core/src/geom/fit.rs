//! Oriented box fitting to a point set (PSA-style box targets for pseudo-instances): the BEV
//! minimum-area rectangle — convex hull (Andrew's monotone chain), then every hull-edge direction
//! (rotating calipers: a minimum-area enclosing rectangle has a side collinear with a hull edge) —
//! and the z extent from the points' min / max.
use crate::geom::boxes::Box3d;

/// Convex hull of BEV points, counter-clockwise, without collinear vertices (a single point or
/// a segment's two ends when degenerate).
pub fn convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p: Vec<[f64; 2]> = points.iter().copied().filter(|q| q[0].is_finite() && q[1].is_finite()).collect();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let it: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
        for &q in it {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop(); // the last point of each chain starts the other
    }
    hull
}

/// A BEV rectangle: centre, `[l, w]` with `l ≥ w` along `yaw`, yaw in [−π/2, π/2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub center: [f64; 2],
    pub size: [f64; 2],
    pub yaw: f64,
}

/// Minimum-area rectangle enclosing `points` (None when there are none).
pub fn min_area_rect(points: &[[f64; 2]]) -> Option<Rect> {
    let hull = convex_hull(points);
    if hull.is_empty() {
        return None;
    }
    // Candidate directions: every hull edge (one direction, the x axis, for a single point).
    let dirs: Vec<f64> = if hull.len() == 1 {
        vec![0.0]
    } else {
        (0..hull.len())
            .map(|i| {
                let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
                (b[1] - a[1]).atan2(b[0] - a[0])
            })
            .collect()
    };
    let mut best: Option<(f64, Rect)> = None;
    for th in dirs {
        let (s, c) = th.sin_cos();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for q in &hull {
            let u = [c * q[0] + s * q[1], -s * q[0] + c * q[1]];
            for a in 0..2 {
                lo[a] = lo[a].min(u[a]);
                hi[a] = hi[a].max(u[a]);
            }
        }
        let ext = [hi[0] - lo[0], hi[1] - lo[1]];
        let area = ext[0] * ext[1];
        let mid = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        let center = [c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]];
        // Longer side first; its direction is the yaw.
        let (size, yaw) = if ext[0] >= ext[1] { (ext, th) } else { ([ext[1], ext[0]], th + std::f64::consts::FRAC_PI_2) };
        let rect = Rect { center, size, yaw: wrap_half_pi(yaw) };
        // Ties (a square, a segment) keep the first edge: deterministic.
        if best.as_ref().map(|(a, _)| area < *a - 1e-12).unwrap_or(true) {
            best = Some((area, rect));
        }
    }
    best.map(|(_, r)| r)
}

/// Angle modulo π into [−π/2, π/2).
pub fn wrap_half_pi(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    (a + 0.5 * pi).rem_euclid(pi) - 0.5 * pi
}

/// Oriented box around `points` (metres): BEV minimum-area rectangle, z from min to max; `pad` is
/// added to every side length (e.g. one voxel, when the points are voxel centres). The heading is
/// only defined modulo π (yaw in [−π/2, π/2), `l ≥ w`).
pub fn fit_box(points: &[[f64; 3]], pad: f64) -> Option<Box3d> {
    let bev: Vec<[f64; 2]> = points.iter().map(|p| [p[0], p[1]]).collect();
    let r = min_area_rect(&bev)?;
    let (zlo, zhi) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p[2]), b.max(p[2])));
    Some(Box3d::new([r.center[0], r.center[1], 0.5 * (zlo + zhi)], [r.size[0] + pad, r.size[1] + pad, zhi - zlo + pad], r.yaw))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    #[test]
    fn hull_of_a_square_with_interior_and_collinear_points() {
        let mut pts = vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 0.0], [1.0, 1.0], [0.5, 1.5]];
        pts.extend(pts.clone());
        let h = convex_hull(&pts);
        assert_eq!(h, vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]);
        assert_eq!(convex_hull(&[[1.0, 1.0], [1.0, 1.0]]), vec![[1.0, 1.0]]);
    }

    #[test]
    fn planted_rectangles_are_recovered() {
        let mut rng = Rng::new(11);
        for case in 0..20 {
            let (l, w) = (rng.range(2.0, 6.0), rng.range(0.8, 1.9));
            let yaw = rng.range(-3.0, 3.0);
            let c = [rng.range(-40.0, 40.0), rng.range(-40.0, 40.0), rng.range(-1.0, 1.0)];
            let h = rng.range(1.0, 2.5);
            let (s, co) = (yaw.sin(), yaw.cos());
            // The four BEV corners (top and bottom) plus interior and edge points, shuffled.
            let mut pts = Vec::new();
            for (u, v) in [(0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)] {
                for z in [-0.5, 0.5] {
                    pts.push([c[0] + co * u * l - s * v * w, c[1] + s * u * l + co * v * w, c[2] + z * h]);
                }
            }
            for _ in 0..200 {
                let (u, v, z) = (rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(-0.5, 0.5));
                pts.push([c[0] + co * u * l - s * v * w, c[1] + s * u * l + co * v * w, c[2] + z * h]);
            }
            rng.shuffle(&mut pts);
            let b = fit_box(&pts, 0.0).unwrap();
            for a in 0..3 {
                assert!((b.center[a] - c[a]).abs() < 1e-6, "case {case}: centre {:?} vs {c:?}", b.center);
            }
            assert!((b.size[0] - l).abs() < 1e-6 && (b.size[1] - w).abs() < 1e-6 && (b.size[2] - h).abs() < 1e-6, "{:?}", b.size);
            let dy = wrap_half_pi(b.yaw - yaw);
            assert!(dy.abs() < 1e-6, "case {case}: yaw {} vs {yaw} (mod π)", b.yaw);
            // Padding grows every side.
            let p = fit_box(&pts, 0.2).unwrap();
            assert!((p.size[0] - l - 0.2).abs() < 1e-6 && (p.size[2] - h - 0.2).abs() < 1e-6);
        }
    }

    #[test]
    fn degenerate_inputs() {
        assert!(fit_box(&[], 0.0).is_none());
        let b = fit_box(&[[1.0, 2.0, 3.0]], 0.2).unwrap();
        assert_eq!((b.center, b.size), ([1.0, 2.0, 3.0], [0.2, 0.2, 0.2]));
        // Collinear points: a segment of length 4 along 45°.
        let seg: Vec<[f64; 3]> = (0..5).map(|i| [i as f64, i as f64, 0.0]).collect();
        let b = fit_box(&seg, 0.0).unwrap();
        assert!((b.size[0] - (2.0 * 16f64).sqrt()).abs() < 1e-9 && b.size[1].abs() < 1e-9, "{:?}", b.size);
        assert!((b.yaw - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
    }
}
