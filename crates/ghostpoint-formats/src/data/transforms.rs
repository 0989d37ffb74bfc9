//! Augmentations, recorded as transforms. Every geometric augmentation is a linear map plus a
//! translation, `p_view = A · p_orig + t`, composed into one [`ViewTransform`] per view, so that later
//! code can move points, boxes and offset vectors between views (`δ_b = A_b A_a⁻¹ δ_a`). Jitter and
//! crops change points but not the frame, so they are not part of the transform.
use crate::data::scan::{Point, Scan};
use crate::error::Result;
use crate::geom::transform::{mat_vec, Vec3};
use crate::util::rng::Rng;
use serde::{Deserialize, Serialize};

/// One augmentation, applied in list order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Augment {
    /// Rotation about +z by U(−max_angle, max_angle) radians, with probability `p`.
    RotateZ { max_angle: f64, p: f64 },
    /// Uniform isotropic scale in [min, max].
    Scale { min: f64, max: f64 },
    /// Mirror x and y, each independently with probability `p`.
    Flip { p: f64 },
    /// Per-point Gaussian noise N(0, sigma²) clipped to ±clip (metres); points only.
    Jitter { sigma: f64, clip: f64 },
    /// Keep points (and boxes whose centre is) inside [min, max] (the point-cloud range).
    RangeFilter { min: Vec3, max: Vec3 },
    /// Sonata-style crop: keep the U(min_frac, max_frac)·N points nearest a random point.
    Crop { min_frac: f64, max_frac: f64 },
}

impl Augment {
    pub fn validate(&self, key: &str) -> Result<()> {
        use crate::config::{check_positive, check_range};
        match self {
            Augment::RotateZ { max_angle, p } => {
                check_range(&format!("{key}.max_angle"), *max_angle, 0.0, std::f64::consts::PI, true, true)?;
                check_range(&format!("{key}.p"), *p, 0.0, 1.0, true, true)
            }
            Augment::Scale { min, max } => {
                check_positive(&format!("{key}.min"), *min)?;
                check_range(&format!("{key}.max"), *max, *min, f64::INFINITY, true, false)
            }
            Augment::Flip { p } => check_range(&format!("{key}.p"), *p, 0.0, 1.0, true, true),
            Augment::Jitter { sigma, clip } => {
                check_range(&format!("{key}.sigma"), *sigma, 0.0, 1.0, true, true)?;
                check_range(&format!("{key}.clip"), *clip, 0.0, 10.0, true, true)
            }
            Augment::RangeFilter { min, max } => {
                for a in 0..3 {
                    if !(min[a] < max[a]) {
                        return Err(crate::Error::config(
                            format!("{key}.min[{a}]"),
                            format!("{} must be below max[{a}] = {}", min[a], max[a]),
                        ));
                    }
                }
                Ok(())
            }
            Augment::Crop { min_frac, max_frac } => {
                check_range(&format!("{key}.min_frac"), *min_frac, 0.0, 1.0, false, true)?;
                check_range(&format!("{key}.max_frac"), *max_frac, *min_frac, 1.0, true, true)
            }
        }
    }
}

/// `p_view = linear · p + translation`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewTransform {
    pub linear: [[f64; 3]; 3],
    pub translation: Vec3,
}

impl Default for ViewTransform {
    fn default() -> Self {
        ViewTransform { linear: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], translation: [0.0; 3] }
    }
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

impl ViewTransform {
    /// Apply `m` after this transform.
    pub fn then(&self, m: [[f64; 3]; 3]) -> ViewTransform {
        ViewTransform { linear: mat_mul(&m, &self.linear), translation: mat_vec(&m, self.translation) }
    }
    pub fn apply_point(&self, p: Vec3) -> Vec3 {
        let q = mat_vec(&self.linear, p);
        [q[0] + self.translation[0], q[1] + self.translation[1], q[2] + self.translation[2]]
    }
    pub fn apply_vector(&self, v: Vec3) -> Vec3 {
        mat_vec(&self.linear, v)
    }
    /// Uniform scale factor (cube root of |det|).
    pub fn scale(&self) -> f64 {
        let m = &self.linear;
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        det.abs().cbrt()
    }
    /// The inverse linear map (for moving view-space vectors back: `δ_orig = A⁻¹ δ_view`).
    pub fn inverse_linear(&self) -> [[f64; 3]; 3] {
        let m = &self.linear;
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        let c = |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
        let adj = [
            [c(1, 1, 2, 2), -c(0, 1, 2, 2), c(0, 1, 1, 2)],
            [-c(1, 0, 2, 2), c(0, 0, 2, 2), -c(0, 0, 1, 2)],
            [c(1, 0, 2, 1), -c(0, 0, 2, 1), c(0, 0, 1, 1)],
        ];
        adj.map(|row| row.map(|v| v / det))
    }
    /// The map taking vectors of view `self` to view `other`: `A_other · A_self⁻¹`.
    pub fn vector_map_to(&self, other: &ViewTransform) -> [[f64; 3]; 3] {
        mat_mul(&other.linear, &self.inverse_linear())
    }
}

/// Apply the augmentations to a scan (points and boxes), returning the recorded transform.
pub fn augment(scan: &mut Scan, augs: &[Augment], rng: &mut Rng) -> ViewTransform {
    let mut t = ViewTransform::default();
    for a in augs {
        match a {
            Augment::RotateZ { max_angle, p } => {
                if rng.bernoulli(*p) {
                    let th = rng.range(-max_angle, *max_angle);
                    let (s, c) = th.sin_cos();
                    apply_linear(scan, &mut t, [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]);
                }
            }
            Augment::Scale { min, max } => {
                let s = rng.range(*min, *max);
                apply_linear(scan, &mut t, [[s, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, s]]);
            }
            Augment::Flip { p } => {
                let fx = if rng.bernoulli(*p) { -1.0 } else { 1.0 };
                let fy = if rng.bernoulli(*p) { -1.0 } else { 1.0 };
                if fx < 0.0 || fy < 0.0 {
                    // Mirroring x negates x; mirroring y negates y.
                    apply_linear(scan, &mut t, [[fx, 0.0, 0.0], [0.0, fy, 0.0], [0.0, 0.0, 1.0]]);
                }
            }
            Augment::Jitter { sigma, clip } => {
                let (s, c) = (*sigma as f32, *clip as f32);
                for p in scan.points.iter_mut() {
                    let (a, b) = rng.normal_pair_f32();
                    let (d, _) = rng.normal_pair_f32();
                    p[0] += (a * s).clamp(-c, c);
                    p[1] += (b * s).clamp(-c, c);
                    p[2] += (d * s).clamp(-c, c);
                }
            }
            Augment::RangeFilter { min, max } => range_filter(scan, *min, *max),
            Augment::Crop { min_frac, max_frac } => crop(scan, rng.range(*min_frac, *max_frac), rng),
        }
    }
    t
}

fn apply_linear(scan: &mut Scan, t: &mut ViewTransform, m: [[f64; 3]; 3]) {
    let mf = m.map(|r| r.map(|v| v as f32));
    for p in scan.points.iter_mut() {
        let (x, y, z) = (p[0], p[1], p[2]);
        p[0] = mf[0][0] * x + mf[0][1] * y + mf[0][2] * z;
        p[1] = mf[1][0] * x + mf[1][1] * y + mf[1][2] * z;
        p[2] = mf[2][0] * x + mf[2][1] * y + mf[2][2] * z;
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let s = det.abs().cbrt();
    for a in scan.boxes.iter_mut() {
        let b = &mut a.bbox;
        b.center = mat_vec(&m, b.center);
        let h = mat_vec(&m, [b.yaw.cos(), b.yaw.sin(), 0.0]);
        b.yaw = h[1].atan2(h[0]);
        b.size = [b.size[0] * s, b.size[1] * s, b.size[2] * s];
        let v = mat_vec(&m, [b.velocity[0], b.velocity[1], 0.0]);
        b.velocity = [v[0], v[1]];
    }
    *t = t.then(m);
}

/// Keep the rows of every per-point array selected by `keep`.
pub fn retain_points(scan: &mut Scan, keep: &[bool]) {
    fn sel<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
        let mut i = 0;
        v.retain(|_| {
            let k = keep[i];
            i += 1;
            k
        });
    }
    sel(&mut scan.points, keep);
    if let Some(r) = scan.ring.as_mut() {
        sel(r, keep);
    }
    if let Some(s) = scan.semantic.as_mut() {
        sel(s, keep);
    }
    if let Some(p) = scan.panoptic.as_mut() {
        sel(p, keep);
    }
}

/// Whether a point lies in the box `[min, max]` (bounds included), as `RangeFilter` keeps it.
pub fn inside(p: &Point, min: Vec3, max: Vec3) -> bool {
    (0..3).all(|a| (p[a] as f64) >= min[a] && (p[a] as f64) <= max[a])
}

fn range_filter(scan: &mut Scan, min: Vec3, max: Vec3) {
    let keep: Vec<bool> = scan.points.iter().map(|p| inside(p, min, max)).collect();
    retain_points(scan, &keep);
    scan.boxes.retain(|a| (0..2).all(|k| a.bbox.center[k] >= min[k] && a.bbox.center[k] <= max[k]));
}

fn crop(scan: &mut Scan, frac: f64, rng: &mut Rng) {
    let n = scan.points.len();
    let keep_n = ((frac * n as f64).round() as usize).clamp(1.min(n), n);
    if n == 0 || keep_n == n {
        return;
    }
    let c = scan.points[rng.below(n as u64) as usize];
    let mut d: Vec<(f32, usize)> = scan
        .points
        .iter()
        .enumerate()
        .map(|(i, p)| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2), i))
        .collect();
    d.select_nth_unstable_by(keep_n - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut keep = vec![false; n];
    for &(_, i) in &d[..keep_n] {
        keep[i] = true;
    }
    retain_points(scan, &keep);
}

/// The standard outdoor augmentations (Pointcept's nuScenes pipeline).
pub fn standard_augments() -> Vec<Augment> {
    vec![
        Augment::RotateZ { max_angle: std::f64::consts::PI, p: 0.5 },
        Augment::Scale { min: 0.9, max: 1.1 },
        Augment::Flip { p: 0.5 },
        Augment::Jitter { sigma: 0.005, clip: 0.02 },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::scan::Annotation;
    use crate::geom::boxes::Box3d;

    fn scan() -> Scan {
        let mut b = Box3d::new([5.0, 1.0, 0.5], [4.0, 2.0, 1.5], 0.3);
        b.velocity = [1.0, 0.5];
        Scan {
            points: vec![[5.0, 1.0, 0.5, 0.5, 0.0], [6.5, 1.2, 0.2, 0.1, 0.0], [-20.0, 3.0, 1.0, 0.0, 0.05]],
            boxes: vec![Annotation {
                bbox: b,
                label: None,
                category: "vehicle.car".into(),
                instance: "i".into(),
                num_lidar_pts: 2,
                attribute: String::new(),
                difficulty: 0,
            }],
            ..Default::default()
        }
    }

    #[test]
    fn recorded_transform_maps_points_boxes_and_vectors() {
        let augs =
            vec![Augment::RotateZ { max_angle: 3.1, p: 1.0 }, Augment::Scale { min: 0.9, max: 1.1 }, Augment::Flip { p: 0.5 }];
        for seed in 0..20 {
            let orig = scan();
            let mut s = scan();
            let t = augment(&mut s, &augs, &mut Rng::new(seed));
            for (p, q) in orig.points.iter().zip(&s.points) {
                let m = t.apply_point([p[0] as f64, p[1] as f64, p[2] as f64]);
                for a in 0..3 {
                    assert!((m[a] - q[a] as f64).abs() < 1e-4);
                }
            }
            // Points inside the box stay inside the transformed box.
            assert!(s.boxes[0].bbox.contains([s.points[0][0] as f64, s.points[0][1] as f64, s.points[0][2] as f64]));
            assert!(s.boxes[0].bbox.contains([s.points[1][0] as f64, s.points[1][1] as f64, s.points[1][2] as f64]));
            assert!((s.boxes[0].bbox.size[0] / 4.0 - t.scale()).abs() < 1e-9);
            // Velocity is a vector: it follows the linear part.
            let v = t.apply_vector([1.0, 0.5, 0.0]);
            assert!((s.boxes[0].bbox.velocity[0] - v[0]).abs() < 1e-9);
            // Inverse linear really inverts.
            let back = mat_vec(&t.inverse_linear(), v);
            assert!((back[0] - 1.0).abs() < 1e-9 && (back[1] - 0.5).abs() < 1e-9);
        }
    }

    #[test]
    fn range_filter_crop_and_validation() {
        let mut s = scan();
        augment(&mut s, &[Augment::RangeFilter { min: [-10.0, -10.0, -5.0], max: [10.0, 10.0, 3.0] }], &mut Rng::new(0));
        assert_eq!(s.points.len(), 2);
        let mut s = scan();
        augment(&mut s, &[Augment::Crop { min_frac: 0.6, max_frac: 0.7 }], &mut Rng::new(0));
        assert_eq!(s.points.len(), 2);
        assert!(Augment::Scale { min: -1.0, max: 1.0 }.validate("aug[0]").unwrap_err().to_string().contains("aug[0].min"));
        assert!(Augment::Flip { p: 1.5 }.validate("aug[1]").is_err());
    }
}
