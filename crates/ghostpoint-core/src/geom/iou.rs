//! Rotated-box overlap: the intersection of two bird's-eye-view (BEV) rectangles by convex polygon
//! clipping (Sutherland–Hodgman: clip one rectangle by each edge of the other) and the shoelace
//! area, then BEV IoU and the IoU of upright 3-D boxes (BEV intersection × z-overlap over the union
//! of the volumes). This is the geometry used by rotated NMS (OpenPCDet's `nms_gpu` compares BEV
//! IoUs) and by the Waymo evaluator (its `ComputeIoU3d` is BEV-polygon intersection × z overlap).
//!
//! Robustness: boxes with a non-positive or non-finite dimension have IoU 0; pairs whose centres are
//! farther apart than the sum of the half-diagonals are rejected before clipping; identical, nested
//! and touching boxes are handled by the clipping itself (touching boxes give area 0, up to rounding).
use crate::geom::boxes::Box3d;

type P2 = [f64; 2];

/// Signed area of a polygon (shoelace formula): positive when the vertices run counter-clockwise.
pub fn signed_area(poly: &[P2]) -> f64 {
    if poly.len() < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        s += a[0] * b[1] - a[1] * b[0];
    }
    0.5 * s
}

/// Which side of the directed line p → q the point x is on (> 0: left).
fn side(p: P2, q: P2, x: P2) -> f64 {
    (q[0] - p[0]) * (x[1] - p[1]) - (q[1] - p[1]) * (x[0] - p[0])
}

/// Intersection polygon of two convex polygons given counter-clockwise. Each edge of `clip` cuts
/// away the part of the running subject polygon that lies to its right. Returns the vertices of the
/// (possibly empty or degenerate) intersection, counter-clockwise.
pub fn convex_intersection(subject: &[P2], clip: &[P2]) -> Vec<P2> {
    let mut out: Vec<P2> = subject.to_vec();
    let mut input: Vec<P2> = Vec::with_capacity(16);
    for e in 0..clip.len() {
        if out.is_empty() {
            break;
        }
        let p = clip[e];
        let q = clip[(e + 1) % clip.len()];
        std::mem::swap(&mut input, &mut out);
        out.clear();
        for i in 0..input.len() {
            let cur = input[i];
            let prev = input[(i + input.len() - 1) % input.len()];
            let s_cur = side(p, q, cur);
            let s_prev = side(p, q, prev);
            let cur_in = s_cur >= 0.0;
            let prev_in = s_prev >= 0.0;
            if cur_in != prev_in {
                // The edge prev → cur crosses the clip line; the signs differ, so the denominator is
                // non-zero.
                let t = s_prev / (s_prev - s_cur);
                out.push([prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])]);
            }
            if cur_in {
                out.push(cur);
            }
        }
    }
    out
}

fn valid_dims(b: &Box3d, dims: usize) -> bool {
    b.size[..dims].iter().all(|d| d.is_finite() && *d > 0.0) && b.center.iter().all(|c| c.is_finite()) && b.yaw.is_finite()
}

/// True when the BEV footprints cannot overlap (centre distance beyond the half-diagonals).
fn far_apart(a: &Box3d, b: &Box3d) -> bool {
    let ra = 0.5 * a.size[0].hypot(a.size[1]);
    let rb = 0.5 * b.size[0].hypot(b.size[1]);
    let dx = a.center[0] - b.center[0];
    let dy = a.center[1] - b.center[1];
    dx * dx + dy * dy > (ra + rb) * (ra + rb)
}

/// Area of the intersection of the two BEV rectangles (0 for invalid boxes).
pub fn bev_intersection_area(a: &Box3d, b: &Box3d) -> f64 {
    if !valid_dims(a, 2) || !valid_dims(b, 2) || far_apart(a, b) {
        return 0.0;
    }
    let pa = a.bev_corners();
    let pb = b.bev_corners();
    let inter = convex_intersection(&pa, &pb);
    let area = signed_area(&inter);
    let cap = (a.size[0] * a.size[1]).min(b.size[0] * b.size[1]);
    area.clamp(0.0, cap)
}

/// BEV IoU of two rotated rectangles, in [0, 1].
pub fn bev_iou(a: &Box3d, b: &Box3d) -> f64 {
    let inter = bev_intersection_area(a, b);
    if inter <= 0.0 {
        return 0.0;
    }
    let union = a.size[0] * a.size[1] + b.size[0] * b.size[1] - inter;
    if union <= 0.0 {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0)
}

/// Length of the overlap of the closed z-intervals of the two boxes (negative when disjoint).
pub fn z_overlap(a: &Box3d, b: &Box3d) -> f64 {
    let lo = (a.center[2] - 0.5 * a.size[2]).max(b.center[2] - 0.5 * b.size[2]);
    let hi = (a.center[2] + 0.5 * a.size[2]).min(b.center[2] + 0.5 * b.size[2]);
    hi - lo
}

/// Intersection volume of two upright 3-D boxes (0 for invalid boxes).
pub fn intersection_volume(a: &Box3d, b: &Box3d) -> f64 {
    if !valid_dims(a, 3) || !valid_dims(b, 3) {
        return 0.0;
    }
    let dz = z_overlap(a, b);
    if dz <= 0.0 {
        return 0.0;
    }
    bev_intersection_area(a, b) * dz
}

/// IoU of two upright 3-D boxes (rotation about z only), in [0, 1].
pub fn iou_3d(a: &Box3d, b: &Box3d) -> f64 {
    let inter = intersection_volume(a, b);
    if inter <= 0.0 {
        return 0.0;
    }
    let union = a.volume() + b.volume() - inter;
    if union <= 0.0 {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    fn bx(x: f64, y: f64, l: f64, w: f64, yaw: f64) -> Box3d {
        Box3d::new([x, y, 0.0], [l, w, 1.0], yaw)
    }

    #[test]
    fn identical_disjoint_touching() {
        let a = bx(1.0, 2.0, 4.0, 2.0, 0.7);
        assert!((bev_iou(&a, &a) - 1.0).abs() < 1e-12);
        assert!((iou_3d(&a, &a) - 1.0).abs() < 1e-12);
        // Same rectangle described with the heading turned by pi.
        let flipped = bx(1.0, 2.0, 4.0, 2.0, 0.7 + PI);
        assert!((bev_iou(&a, &flipped) - 1.0).abs() < 1e-12);
        // Same rectangle with l and w swapped and a quarter turn.
        let swapped = bx(1.0, 2.0, 2.0, 4.0, 0.7 + FRAC_PI_2);
        assert!((bev_iou(&a, &swapped) - 1.0).abs() < 1e-9);
        let far = bx(100.0, 2.0, 4.0, 2.0, 0.7);
        assert_eq!(bev_iou(&a, &far), 0.0);
        // Axis-aligned squares sharing an edge: intersection area 0.
        let s1 = bx(0.0, 0.0, 2.0, 2.0, 0.0);
        let s2 = bx(2.0, 0.0, 2.0, 2.0, 0.0);
        assert!(bev_intersection_area(&s1, &s2).abs() < 1e-12);
        // Sharing only a corner.
        let s3 = bx(2.0, 2.0, 2.0, 2.0, 0.0);
        assert!(bev_intersection_area(&s1, &s3).abs() < 1e-12);
    }

    #[test]
    fn half_overlap_nested_and_rotated_square() {
        let s1 = bx(0.0, 0.0, 2.0, 2.0, 0.0);
        let s2 = bx(1.0, 0.0, 2.0, 2.0, 0.0);
        assert!((bev_intersection_area(&s1, &s2) - 2.0).abs() < 1e-12);
        assert!((bev_iou(&s1, &s2) - 2.0 / 6.0).abs() < 1e-12);
        // Nested: small square fully inside a large rotated one.
        let big = bx(0.0, 0.0, 10.0, 10.0, 0.3);
        let small = bx(0.5, -0.5, 1.0, 2.0, -1.1);
        assert!((bev_intersection_area(&big, &small) - 2.0).abs() < 1e-12);
        assert!((bev_iou(&big, &small) - 2.0 / 100.0).abs() < 1e-12);
        // Unit-half-size square (side 2) vs the same square turned 45 degrees: the intersection is a
        // regular octagon with area 8 (sqrt 2 - 1).
        let r = bx(0.0, 0.0, 2.0, 2.0, FRAC_PI_4);
        let oct = 8.0 * (2f64.sqrt() - 1.0);
        assert!((bev_intersection_area(&s1, &r) - oct).abs() < 1e-12);
        assert!((bev_iou(&s1, &r) - oct / (8.0 - oct)).abs() < 1e-12);
    }

    #[test]
    fn upright_3d_iou_uses_z_overlap() {
        let a = Box3d::new([0.0, 0.0, 0.0], [2.0, 2.0, 2.0], 0.0);
        let b = Box3d::new([1.0, 0.0, 1.0], [2.0, 2.0, 2.0], 0.0);
        // BEV intersection 2, z overlap 1 → 2; volumes 8 + 8.
        assert!((intersection_volume(&a, &b) - 2.0).abs() < 1e-12);
        assert!((iou_3d(&a, &b) - 2.0 / 14.0).abs() < 1e-12);
        let above = Box3d::new([0.0, 0.0, 2.0], [2.0, 2.0, 2.0], 0.0);
        assert_eq!(iou_3d(&a, &above), 0.0); // touching in z
        let degenerate = Box3d::new([0.0, 0.0, 0.0], [2.0, 0.0, 2.0], 0.0);
        assert_eq!(iou_3d(&a, &degenerate), 0.0);
        let nan = Box3d::new([f64::NAN, 0.0, 0.0], [2.0, 2.0, 2.0], 0.0);
        assert_eq!(iou_3d(&a, &nan), 0.0);
        assert_eq!(bev_iou(&a, &nan), 0.0);
    }

    /// Monte-Carlo estimate of the BEV intersection area on seeded random pairs.
    #[test]
    fn monte_carlo_agrees_with_clipping() {
        let mut rng = Rng::new(20_240_611);
        let n_samples = 40_000;
        for _ in 0..25 {
            let a = bx(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(0.5, 4.0), rng.range(0.5, 3.0), rng.range(-PI, PI));
            let b = bx(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(0.5, 4.0), rng.range(0.5, 3.0), rng.range(-PI, PI));
            // Sample uniformly in a square that contains box a; count points in both.
            let half = 0.5 * a.size[0].hypot(a.size[1]);
            let side = 2.0 * half;
            let mut hits = 0usize;
            for _ in 0..n_samples {
                let p = [a.center[0] + rng.range(-half, half), a.center[1] + rng.range(-half, half), 0.0];
                if a.contains(p) && b.contains(p) {
                    hits += 1;
                }
            }
            let frac = hits as f64 / n_samples as f64;
            let est = frac * side * side;
            let sigma = (frac * (1.0 - frac) / n_samples as f64).sqrt() * side * side;
            let exact = bev_intersection_area(&a, &b);
            assert!(
                (est - exact).abs() <= 4.0 * sigma + 2.0 * side * side / n_samples as f64,
                "MC {est} vs exact {exact} (sigma {sigma}) for {a:?} {b:?}"
            );
            let iou = bev_iou(&a, &b);
            assert!((0.0..=1.0).contains(&iou));
            assert!((iou - bev_iou(&b, &a)).abs() < 1e-9, "IoU must be symmetric");
        }
    }
}
