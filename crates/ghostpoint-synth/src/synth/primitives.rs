//! Geometric primitives of the synthetic world and their ray intersection, point-inside test, bounds and
//! deterministic surface sampling. Every primitive lives in its own local frame (a rotation + a position
//! in the global frame, metres); rays are moved into that frame, intersected there, and the hit normal is
//! rotated back. Rotations are rigid, so the ray parameter `t` (metres along a unit direction) is the same
//! in both frames.
use crate::geom::transform::{add, cross, dot, mat_vec, norm, scale, sub, Vec3};

/// Row-major 3×3 rotation; its columns are the local axes expressed in the global frame.
pub type Mat3 = [[f64; 3]; 3];

/// The identity rotation.
pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// `Rᵀ v` (global → local for a rotation `R`).
pub fn mat_t_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

/// `a · b` for rotations (apply `b` first).
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

/// Rotation from its three columns (the local x, y, z axes in the parent frame).
pub fn from_cols(ex: Vec3, ey: Vec3, ez: Vec3) -> Mat3 {
    [[ex[0], ey[0], ez[0]], [ex[1], ey[1], ez[1]], [ex[2], ey[2], ez[2]]]
}

/// Rotation about +z by `yaw` radians.
pub fn rot_z(yaw: f64) -> Mat3 {
    let (s, c) = yaw.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// A rotation whose local z axis is `axis` (any length > 0); the other two axes are chosen
/// deterministically. Used for cylinders and frusta that are not upright.
pub fn frame_with_z(axis: Vec3) -> Mat3 {
    let n = norm(axis);
    let ez = if n > 0.0 { scale(axis, 1.0 / n) } else { [0.0, 0.0, 1.0] };
    let helper = if ez[2].abs() < 0.9 { [0.0, 0.0, 1.0] } else { [1.0, 0.0, 0.0] };
    let ex = normalize(cross(helper, ez));
    let ey = cross(ez, ex);
    from_cols(ex, ey, ez)
}

/// `v / |v|` (returns +z for a zero vector).
pub fn normalize(v: Vec3) -> Vec3 {
    let n = norm(v);
    if n > 0.0 {
        scale(v, 1.0 / n)
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// A shape in its local frame (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Axis-aligned box centred on the origin, half extents along local x, y, z.
    Cuboid { half: Vec3 },
    /// Solid cylinder along local z, centred on the origin, spanning `z ∈ [-half_len, half_len]`.
    Cylinder { radius: f64, half_len: f64 },
    /// Solid ellipsoid centred on the origin with semi-axes along local x, y, z (a sphere when equal).
    Ellipsoid { radii: Vec3 },
    /// Solid truncated cone along local z from `z = 0` (radius `r_bottom`) to `z = height` (radius
    /// `r_top`; 0 gives a cone with its apex on top).
    Frustum { r_bottom: f64, r_top: f64, height: f64 },
}

/// What a ray hit: the lidarseg category, the object instance (0 = static "stuff", else object id + 1),
/// the diffuse reflectivity in [0, 1] that drives the intensity, and for porous volumes (foliage) the
/// mean free path of a laser inside them (m; 0 = solid surface).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    pub category: u8,
    pub instance: u32,
    pub reflectivity: f32,
    pub free_path: f32,
}

/// A placed shape: `p_global = rot · p_local + pos`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub rot: Mat3,
    pub pos: Vec3,
    pub surface: Surface,
}

/// Axis-aligned bounding box in the global frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub lo: Vec3,
    pub hi: Vec3,
}

impl Aabb {
    /// The empty box (union identity).
    pub const EMPTY: Aabb = Aabb { lo: [f64::INFINITY; 3], hi: [f64::NEG_INFINITY; 3] };

    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            lo: [self.lo[0].min(o.lo[0]), self.lo[1].min(o.lo[1]), self.lo[2].min(o.lo[2])],
            hi: [self.hi[0].max(o.hi[0]), self.hi[1].max(o.hi[1]), self.hi[2].max(o.hi[2])],
        }
    }
    pub fn grow(&self, p: Vec3) -> Aabb {
        self.union(&Aabb { lo: p, hi: p })
    }
    pub fn center(&self) -> Vec3 {
        scale(add(self.lo, self.hi), 0.5)
    }
    /// Surface area (the SAH cost weight); 0 for an empty box.
    pub fn area(&self) -> f64 {
        let d = sub(self.hi, self.lo);
        if d.iter().any(|v| *v < 0.0) {
            return 0.0;
        }
        2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
    }
    /// Slab test: the entry distance of the ray `o + t d` (given `1/d`) if it meets the box within
    /// `[0, t_max]`.
    #[inline]
    pub fn hit(&self, o: Vec3, inv_d: Vec3, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for a in 0..3 {
            let ta = (self.lo[a] - o[a]) * inv_d[a];
            let tb = (self.hi[a] - o[a]) * inv_d[a];
            let (near, far) = if ta < tb { (ta, tb) } else { (tb, ta) };
            // `max`/`min` ignore a NaN operand (origin exactly on a slab of a parallel ray), which keeps
            // the test conservative.
            t0 = t0.max(near);
            t1 = t1.min(far);
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

/// A ray–primitive hit: distance along the (unit) ray and the outward unit normal, global frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeHit {
    pub t: f64,
    pub normal: Vec3,
}

/// The real roots of `a t² + b t + c`, ascending (a repeated root when the equation is linear).
fn quadratic_roots(a: f64, b: f64, c: f64) -> Option<(f64, f64)> {
    if a.abs() < 1e-14 {
        if b.abs() < 1e-14 {
            return None;
        }
        let t = -c / b;
        return Some((t, t));
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    // Numerically stable pair of roots.
    let q = -0.5 * (b + b.signum() * sq);
    let (r0, r1) = if q != 0.0 { (q / a, c / q) } else { (-0.5 * b / a, -0.5 * b / a) };
    Some(if r0 < r1 { (r0, r1) } else { (r1, r0) })
}

/// Intersection of a ray with a shape, all in the shape's local frame. Returns the nearest `t` in
/// `(t_min, t_max)` and the local outward normal (not necessarily unit).
pub fn intersect_local(shape: &Shape, o: Vec3, d: Vec3, t_min: f64, t_max: f64) -> Option<(f64, Vec3)> {
    let mut best: Option<(f64, Vec3)> = None;
    let mut consider = |t: f64, n: Vec3| {
        if t > t_min && t < t_max && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, n));
        }
    };
    match *shape {
        Shape::Cuboid { half } => {
            let mut t0 = f64::NEG_INFINITY;
            let mut t1 = f64::INFINITY;
            let (mut n0, mut n1) = ([0.0; 3], [0.0; 3]);
            for a in 0..3 {
                if d[a].abs() < 1e-15 {
                    if o[a].abs() > half[a] {
                        return None;
                    }
                    continue;
                }
                let inv = 1.0 / d[a];
                let (mut ta, mut tb) = ((-half[a] - o[a]) * inv, (half[a] - o[a]) * inv);
                let mut na = [0.0; 3];
                na[a] = -1.0;
                let mut nb = [0.0; 3];
                nb[a] = 1.0;
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                    std::mem::swap(&mut na, &mut nb);
                }
                if ta > t0 {
                    t0 = ta;
                    n0 = na;
                }
                if tb < t1 {
                    t1 = tb;
                    n1 = nb;
                }
                if t0 > t1 {
                    return None;
                }
            }
            consider(t0, n0);
            // A ray starting inside leaves through the far face.
            consider(t1, n1);
        }
        Shape::Cylinder { radius, half_len } => {
            let a = d[0] * d[0] + d[1] * d[1];
            let b = 2.0 * (o[0] * d[0] + o[1] * d[1]);
            let c = o[0] * o[0] + o[1] * o[1] - radius * radius;
            if a > 1e-15 {
                if let Some((r0, r1)) = quadratic_roots(a, b, c) {
                    for t in [r0, r1] {
                        let z = o[2] + t * d[2];
                        if z.abs() <= half_len {
                            consider(t, [o[0] + t * d[0], o[1] + t * d[1], 0.0]);
                        }
                    }
                }
            }
            if d[2].abs() > 1e-15 {
                for zc in [-half_len, half_len] {
                    let t = (zc - o[2]) / d[2];
                    let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
                    if x * x + y * y <= radius * radius {
                        consider(t, [0.0, 0.0, zc.signum()]);
                    }
                }
            }
        }
        Shape::Ellipsoid { radii } => {
            let os = [o[0] / radii[0], o[1] / radii[1], o[2] / radii[2]];
            let ds = [d[0] / radii[0], d[1] / radii[1], d[2] / radii[2]];
            if let Some((r0, r1)) = quadratic_roots(dot(ds, ds), 2.0 * dot(os, ds), dot(os, os) - 1.0) {
                for t in [r0, r1] {
                    let p = add(o, scale(d, t));
                    consider(t, [p[0] / (radii[0] * radii[0]), p[1] / (radii[1] * radii[1]), p[2] / (radii[2] * radii[2])]);
                }
            }
        }
        Shape::Frustum { r_bottom, r_top, height } => {
            // Lateral surface x² + y² = (r_bottom + k z)², z ∈ [0, height].
            let k = (r_top - r_bottom) / height;
            let rz0 = r_bottom + k * o[2];
            let a = d[0] * d[0] + d[1] * d[1] - k * k * d[2] * d[2];
            let b = 2.0 * (o[0] * d[0] + o[1] * d[1] - k * d[2] * rz0);
            let c = o[0] * o[0] + o[1] * o[1] - rz0 * rz0;
            if let Some((r0, r1)) = quadratic_roots(a, b, c) {
                for t in [r0, r1] {
                    let p = add(o, scale(d, t));
                    // The quadric is a double cone: keep the nappe with a non-negative radius.
                    if p[2] >= 0.0 && p[2] <= height && r_bottom + k * p[2] >= 0.0 {
                        consider(t, [p[0], p[1], -k * (r_bottom + k * p[2])]);
                    }
                }
            }
            if d[2].abs() > 1e-15 {
                for (zc, r, nz) in [(0.0, r_bottom, -1.0), (height, r_top, 1.0)] {
                    if r <= 0.0 {
                        continue;
                    }
                    let t = (zc - o[2]) / d[2];
                    let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
                    if x * x + y * y <= r * r {
                        consider(t, [0.0, 0.0, nz]);
                    }
                }
            }
        }
    }
    best
}

/// Whether a local-frame point is inside the shape grown by `margin` metres (approximately, for the
/// curved shapes: the radii are grown).
pub fn contains_local(shape: &Shape, p: Vec3, margin: f64) -> bool {
    match *shape {
        Shape::Cuboid { half } => (0..3).all(|a| p[a].abs() <= half[a] + margin),
        Shape::Cylinder { radius, half_len } => {
            let r = radius + margin;
            r >= 0.0 && p[2].abs() <= half_len + margin && p[0] * p[0] + p[1] * p[1] <= r * r
        }
        Shape::Ellipsoid { radii } => {
            let g = [radii[0] + margin, radii[1] + margin, radii[2] + margin];
            if g.iter().any(|v| *v <= 0.0) {
                return false;
            }
            let q = [p[0] / g[0], p[1] / g[1], p[2] / g[2]];
            dot(q, q) <= 1.0
        }
        Shape::Frustum { r_bottom, r_top, height } => {
            if p[2] < -margin || p[2] > height + margin {
                return false;
            }
            let z = p[2].clamp(0.0, height);
            let r = r_bottom + (r_top - r_bottom) * z / height + margin;
            r >= 0.0 && p[0] * p[0] + p[1] * p[1] <= r * r
        }
    }
}

/// The 8 corners of a local bounding box of the shape (used for global bounds and box-containment tests).
pub fn local_corners(shape: &Shape) -> [Vec3; 8] {
    let (lo, hi) = match *shape {
        Shape::Cuboid { half } => ([-half[0], -half[1], -half[2]], half),
        Shape::Cylinder { radius, half_len } => ([-radius, -radius, -half_len], [radius, radius, half_len]),
        Shape::Ellipsoid { radii } => ([-radii[0], -radii[1], -radii[2]], radii),
        Shape::Frustum { r_bottom, r_top, height } => {
            let r = r_bottom.max(r_top);
            ([-r, -r, 0.0], [r, r, height])
        }
    };
    let mut c = [[0.0; 3]; 8];
    for (i, v) in c.iter_mut().enumerate() {
        *v = [
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        ];
    }
    c
}

/// Evenly spaced samples on the shape's surface, ~`spacing` metres apart, local frame. Deterministic
/// (grids and Fibonacci lattices, no random numbers).
pub fn sample_local(shape: &Shape, spacing: f64, out: &mut Vec<Vec3>) {
    let s = spacing.max(1e-3);
    let steps = |len: f64| ((len / s).ceil() as usize).max(1);
    // Concentric rings filling a disk of radius r at height z.
    let disk = |r: f64, z: f64, out: &mut Vec<Vec3>| {
        if r <= 0.0 {
            return;
        }
        let nr = steps(r);
        for i in 0..nr {
            let ri = (i as f64 + 0.5) * r / nr as f64;
            let na = steps(std::f64::consts::TAU * ri);
            for j in 0..na {
                let a = std::f64::consts::TAU * (j as f64 + 0.5 * (i % 2) as f64) / na as f64;
                out.push([ri * a.cos(), ri * a.sin(), z]);
            }
        }
    };
    match *shape {
        Shape::Cuboid { half } => {
            for a in 0..3 {
                let (u, v) = ((a + 1) % 3, (a + 2) % 3);
                let (nu, nv) = (steps(2.0 * half[u]), steps(2.0 * half[v]));
                for sign in [-1.0, 1.0] {
                    for i in 0..nu {
                        for j in 0..nv {
                            let mut p = [0.0; 3];
                            p[a] = sign * half[a];
                            p[u] = -half[u] + (i as f64 + 0.5) * 2.0 * half[u] / nu as f64;
                            p[v] = -half[v] + (j as f64 + 0.5) * 2.0 * half[v] / nv as f64;
                            out.push(p);
                        }
                    }
                }
            }
        }
        Shape::Cylinder { radius, half_len } => {
            let (na, nz) = (steps(std::f64::consts::TAU * radius), steps(2.0 * half_len));
            for i in 0..nz {
                let z = -half_len + (i as f64 + 0.5) * 2.0 * half_len / nz as f64;
                for j in 0..na {
                    let a = std::f64::consts::TAU * (j as f64 + 0.5 * (i % 2) as f64) / na as f64;
                    out.push([radius * a.cos(), radius * a.sin(), z]);
                }
            }
            disk(radius, -half_len, out);
            disk(radius, half_len, out);
        }
        Shape::Ellipsoid { radii } => {
            // Fibonacci lattice on the unit sphere, stretched; the count follows the ellipsoid's area
            // (Knud Thomsen's approximation).
            let p = 1.6075;
            let (a, b, c) = (radii[0].powf(p), radii[1].powf(p), radii[2].powf(p));
            let area = 4.0 * std::f64::consts::PI * ((a * b + a * c + b * c) / 3.0).powf(1.0 / p);
            let n = ((area / (s * s)).ceil() as usize).max(4);
            let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
            for i in 0..n {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).max(0.0).sqrt();
                let phi = golden * i as f64;
                out.push([radii[0] * r * phi.cos(), radii[1] * r * phi.sin(), radii[2] * z]);
            }
        }
        Shape::Frustum { r_bottom, r_top, height } => {
            let slant = (height * height + (r_top - r_bottom).powi(2)).sqrt();
            let nz = steps(slant);
            for i in 0..nz {
                let f = (i as f64 + 0.5) / nz as f64;
                let (z, r) = (f * height, r_bottom + f * (r_top - r_bottom));
                let na = steps(std::f64::consts::TAU * r);
                for j in 0..na {
                    let a = std::f64::consts::TAU * (j as f64 + 0.5 * (i % 2) as f64) / na as f64;
                    out.push([r * a.cos(), r * a.sin(), z]);
                }
            }
            disk(r_bottom, 0.0, out);
            disk(r_top, height, out);
        }
    }
}

/// Approximate surface area of a shape, m² (for choosing sample spacings).
pub fn surface_area(shape: &Shape) -> f64 {
    use std::f64::consts::PI;
    match *shape {
        Shape::Cuboid { half } => 8.0 * (half[0] * half[1] + half[1] * half[2] + half[2] * half[0]),
        Shape::Cylinder { radius, half_len } => 2.0 * PI * radius * (2.0 * half_len) + 2.0 * PI * radius * radius,
        Shape::Ellipsoid { radii } => {
            let p = 1.6075;
            let (a, b, c) = (radii[0].powf(p), radii[1].powf(p), radii[2].powf(p));
            4.0 * PI * ((a * b + a * c + b * c) / 3.0).powf(1.0 / p)
        }
        Shape::Frustum { r_bottom, r_top, height } => {
            let slant = (height * height + (r_top - r_bottom).powi(2)).sqrt();
            PI * (r_bottom + r_top) * slant + PI * (r_bottom * r_bottom + r_top * r_top)
        }
    }
}

impl Primitive {
    /// An upright or rotated primitive.
    pub fn new(shape: Shape, rot: Mat3, pos: Vec3, surface: Surface) -> Primitive {
        Primitive { shape, rot, pos, surface }
    }

    /// Global → local.
    #[inline]
    pub fn to_local(&self, p: Vec3) -> Vec3 {
        mat_t_vec(&self.rot, sub(p, self.pos))
    }

    /// Local → global.
    #[inline]
    pub fn to_global(&self, p: Vec3) -> Vec3 {
        add(mat_vec(&self.rot, p), self.pos)
    }

    /// Nearest intersection of the ray `o + t d` (global frame, `d` unit) with `t ∈ (t_min, t_max)`.
    pub fn intersect(&self, o: Vec3, d: Vec3, t_min: f64, t_max: f64) -> Option<ShapeHit> {
        let ol = self.to_local(o);
        let dl = mat_t_vec(&self.rot, d);
        intersect_local(&self.shape, ol, dl, t_min, t_max).map(|(t, n)| ShapeHit { t, normal: normalize(mat_vec(&self.rot, n)) })
    }

    /// Whether a global point lies inside the primitive grown by `margin` metres.
    pub fn contains(&self, p: Vec3, margin: f64) -> bool {
        contains_local(&self.shape, self.to_local(p), margin)
    }

    /// Global-frame bounds (of the rotated local bounding box; conservative).
    pub fn aabb(&self) -> Aabb {
        local_corners(&self.shape).iter().fold(Aabb::EMPTY, |bb, c| bb.grow(self.to_global(*c)))
    }

    /// Surface samples ~`spacing` metres apart, global frame.
    pub fn sample_surface(&self, spacing: f64, out: &mut Vec<Vec3>) {
        let start = out.len();
        sample_local(&self.shape, spacing, out);
        for p in &mut out[start..] {
            *p = self.to_global(*p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SURF: Surface = Surface { category: 28, instance: 0, reflectivity: 0.5, free_path: 0.0 };

    fn hit(p: &Primitive, o: Vec3, d: Vec3) -> Option<ShapeHit> {
        p.intersect(o, normalize(d), 1e-9, 1e9)
    }

    #[test]
    fn rotated_box_hit_distance_and_normal() {
        let b =
            Primitive::new(Shape::Cuboid { half: [2.0, 1.0, 0.5] }, rot_z(std::f64::consts::FRAC_PI_2), [10.0, 0.0, 0.0], SURF);
        // Rotated by 90°: the 2 m half extent is now along global y, 1 m along x.
        let h = hit(&b, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]).expect("hit");
        assert!((h.t - 9.0).abs() < 1e-9, "{}", h.t);
        assert!((h.normal[0] + 1.0).abs() < 1e-9);
        assert!(hit(&b, [0.0, 2.5, 0.0], [1.0, 0.0, 0.0]).is_none());
        assert!(hit(&b, [0.0, 1.9, 0.0], [1.0, 0.0, 0.0]).is_some());
        assert!(hit(&b, [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]).is_none());
        // From inside: leaves through the far face.
        let h = hit(&b, [10.0, 0.0, 0.0], [1.0, 0.0, 0.0]).expect("exit");
        assert!((h.t - 1.0).abs() < 1e-9);
    }

    #[test]
    fn cylinder_side_and_cap() {
        let c = Primitive::new(Shape::Cylinder { radius: 0.5, half_len: 1.0 }, IDENTITY, [5.0, 0.0, 1.0], SURF);
        let h = hit(&c, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]).expect("side");
        assert!((h.t - 4.5).abs() < 1e-9);
        assert!((h.normal[0] + 1.0).abs() < 1e-9);
        let h = hit(&c, [5.0, 0.2, 10.0], [0.0, 0.0, -1.0]).expect("cap");
        assert!((h.t - 8.0).abs() < 1e-9 && (h.normal[2] - 1.0).abs() < 1e-9);
        assert!(hit(&c, [0.0, 0.0, 2.5], [1.0, 0.0, 0.0]).is_none()); // passes over the top
                                                                      // A wheel: axis along y.
        let w =
            Primitive::new(Shape::Cylinder { radius: 0.3, half_len: 0.1 }, frame_with_z([0.0, 1.0, 0.0]), [0.0, 3.0, 0.3], SURF);
        let h = hit(&w, [0.0, 0.0, 0.3], [0.0, 1.0, 0.0]).expect("wheel face");
        assert!((h.t - 2.9).abs() < 1e-9 && (h.normal[1] + 1.0).abs() < 1e-9);
    }

    #[test]
    fn sphere_and_ellipsoid() {
        let s = Primitive::new(Shape::Ellipsoid { radii: [1.0; 3] }, IDENTITY, [0.0, 0.0, 0.0], SURF);
        let h = hit(&s, [-5.0, 0.0, 0.0], [1.0, 0.0, 0.0]).expect("sphere");
        assert!((h.t - 4.0).abs() < 1e-9 && (h.normal[0] + 1.0).abs() < 1e-9);
        let h = hit(&s, [-5.0, 0.6, 0.0], [1.0, 0.0, 0.0]).expect("off-centre");
        assert!((h.t - (5.0 - 0.8)).abs() < 1e-9);
        assert!(hit(&s, [-5.0, 1.01, 0.0], [1.0, 0.0, 0.0]).is_none());
        let e = Primitive::new(Shape::Ellipsoid { radii: [2.0, 1.0, 3.0] }, IDENTITY, [0.0; 3], SURF);
        let h = hit(&e, [0.0, 0.0, 10.0], [0.0, 0.0, -1.0]).expect("top");
        assert!((h.t - 7.0).abs() < 1e-9);
    }

    #[test]
    fn cone_side_apex_and_base() {
        let c = Primitive::new(Shape::Frustum { r_bottom: 0.5, r_top: 0.0, height: 1.0 }, IDENTITY, [3.0, 0.0, 0.0], SURF);
        // At height 0.5 the radius is 0.25.
        let h = hit(&c, [0.0, 0.0, 0.5], [1.0, 0.0, 0.0]).expect("side");
        assert!((h.t - 2.75).abs() < 1e-9, "{}", h.t);
        assert!(h.normal[0] < 0.0 && h.normal[2] > 0.0);
        assert!(hit(&c, [0.0, 0.0, 1.2], [1.0, 0.0, 0.0]).is_none()); // above the apex
        assert!(hit(&c, [0.0, 0.3, 0.5], [1.0, 0.0, 0.0]).is_none()); // outside the radius there
        let h = hit(&c, [3.1, 0.0, -2.0], [0.0, 0.0, 1.0]).expect("base");
        assert!((h.t - 2.0).abs() < 1e-9 && (h.normal[2] + 1.0).abs() < 1e-9);
        // The mirrored nappe of the double cone above the apex must not count.
        assert!(hit(&c, [3.0, 0.0, 5.0], [0.0, 0.0, -1.0]).map(|h| (h.t - 4.0).abs() < 1e-9).unwrap_or(false));
    }

    #[test]
    fn samples_lie_on_the_surface_and_bounds_hold() {
        let shapes = [
            Shape::Cuboid { half: [1.0, 0.5, 0.25] },
            Shape::Cylinder { radius: 0.3, half_len: 0.6 },
            Shape::Ellipsoid { radii: [0.5, 0.8, 1.2] },
            Shape::Frustum { r_bottom: 0.4, r_top: 0.1, height: 0.9 },
        ];
        for shape in shapes {
            let p = Primitive::new(shape, frame_with_z([0.3, 0.2, 1.0]), [1.0, 2.0, 3.0], SURF);
            let mut pts = Vec::new();
            p.sample_surface(0.05, &mut pts);
            let area = surface_area(&shape);
            let n = pts.len() as f64;
            assert!(n > 0.6 * area / 0.0025 && n < 2.0 * area / 0.0025, "{shape:?}: {n} samples, area {area}");
            let bb = p.aabb();
            for q in &pts {
                assert!(p.contains(*q, 1e-6), "{shape:?}: sample outside");
                assert!(!p.contains(*q, -0.01), "{shape:?}: sample deep inside");
                assert!((0..3).all(|a| q[a] >= bb.lo[a] - 1e-9 && q[a] <= bb.hi[a] + 1e-9));
            }
        }
    }
}
