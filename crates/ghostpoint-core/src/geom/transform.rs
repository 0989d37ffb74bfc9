//! Rigid transforms. Quaternions are stored in nuScenes order `[w, x, y, z]` (scalar first).
use serde::{Deserialize, Serialize};

pub type Vec3 = [f64; 3];

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quat {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Quat {
    pub const IDENTITY: Quat = Quat { w: 1.0, x: 0.0, y: 0.0, z: 0.0 };

    pub fn from_wxyz(q: [f64; 4]) -> Quat {
        Quat { w: q[0], x: q[1], y: q[2], z: q[3] }
    }
    pub fn to_wxyz(self) -> [f64; 4] {
        [self.w, self.x, self.y, self.z]
    }
    /// Rotation about +z by `yaw` radians.
    pub fn from_yaw(yaw: f64) -> Quat {
        let h = 0.5 * yaw;
        Quat { w: h.cos(), x: 0.0, y: 0.0, z: h.sin() }
    }
    /// Rotation about a unit axis.
    pub fn from_axis_angle(axis: Vec3, angle: f64) -> Quat {
        let n = norm(axis);
        let (s, c) = (0.5 * angle).sin_cos();
        Quat { w: c, x: s * axis[0] / n, y: s * axis[1] / n, z: s * axis[2] / n }
    }
    /// Intrinsic z-y-x (yaw, pitch, roll) Euler angles.
    pub fn from_ypr(yaw: f64, pitch: f64, roll: f64) -> Quat {
        Quat::from_yaw(yaw).mul(Quat::from_axis_angle([0.0, 1.0, 0.0], pitch)).mul(Quat::from_axis_angle([1.0, 0.0, 0.0], roll))
    }
    pub fn norm(self) -> f64 {
        (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt()
    }
    pub fn normalized(self) -> Quat {
        let n = self.norm();
        Quat { w: self.w / n, x: self.x / n, y: self.y / n, z: self.z / n }
    }
    pub fn conj(self) -> Quat {
        Quat { w: self.w, x: -self.x, y: -self.y, z: -self.z }
    }
    /// Hamilton product `self * o` (apply `o` first, then `self`).
    pub fn mul(self, o: Quat) -> Quat {
        Quat {
            w: self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
            x: self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
            y: self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
            z: self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
        }
    }
    /// Rotation matrix (row-major) of a unit quaternion.
    pub fn to_mat(self) -> [[f64; 3]; 3] {
        let Quat { w, x, y, z } = self.normalized();
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }
    pub fn rotate(self, v: Vec3) -> Vec3 {
        mat_vec(&self.to_mat(), v)
    }
    /// Yaw of the rotated x axis, as nuScenes' `Quaternion.yaw_pitch_roll[0]` (atan2 of the rotation
    /// matrix's (1,0) and (0,0) entries).
    pub fn yaw(self) -> f64 {
        let m = self.to_mat();
        m[1][0].atan2(m[0][0])
    }
}

pub fn mat_vec(m: &[[f64; 3]; 3], v: Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

pub fn norm(v: Vec3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Wrap an angle to [-pi, pi).
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut r = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if r >= std::f64::consts::PI {
        r -= t;
    }
    r
}

/// A rigid transform `p -> R p + t` (nuScenes `calibrated_sensor` / `ego_pose` semantics: maps points
/// of the child frame into the parent frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub rotation: Quat,
    pub translation: Vec3,
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose { rotation: Quat::IDENTITY, translation: [0.0; 3] };

    pub fn new(rotation: Quat, translation: Vec3) -> Pose {
        Pose { rotation, translation }
    }
    pub fn apply(&self, p: Vec3) -> Vec3 {
        add(self.rotation.rotate(p), self.translation)
    }
    /// Rotate a vector (velocity, offset) without translating it.
    pub fn apply_vec(&self, v: Vec3) -> Vec3 {
        self.rotation.rotate(v)
    }
    pub fn inverse(&self) -> Pose {
        let r = self.rotation.conj();
        Pose { rotation: r, translation: scale(r.rotate(self.translation), -1.0) }
    }
    /// `self ∘ inner`: apply `inner` first, then `self`.
    pub fn compose(&self, inner: &Pose) -> Pose {
        Pose { rotation: self.rotation.mul(inner.rotation).normalized(), translation: self.apply(inner.translation) }
    }
    /// Row-major 3×4 matrix in f32 for fast point transforms.
    pub fn to_affine_f32(&self) -> [[f32; 4]; 3] {
        let m = self.rotation.to_mat();
        let t = self.translation;
        let mut a = [[0f32; 4]; 3];
        for r in 0..3 {
            for c in 0..3 {
                a[r][c] = m[r][c] as f32;
            }
            a[r][3] = t[r] as f32;
        }
        a
    }
    /// Row-major 4×4 matrix.
    pub fn to_matrix4(&self) -> [[f64; 4]; 4] {
        let m = self.rotation.to_mat();
        let t = self.translation;
        [
            [m[0][0], m[0][1], m[0][2], t[0]],
            [m[1][0], m[1][1], m[1][2], t[1]],
            [m[2][0], m[2][1], m[2][2], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
    /// From a row-major 4×4 (rotation part must be orthonormal).
    pub fn from_matrix4(m: &[[f64; 4]; 4]) -> Pose {
        let r = [[m[0][0], m[0][1], m[0][2]], [m[1][0], m[1][1], m[1][2]], [m[2][0], m[2][1], m[2][2]]];
        Pose { rotation: quat_from_mat(&r), translation: [m[0][3], m[1][3], m[2][3]] }
    }
}

/// Quaternion of an orthonormal rotation matrix (Shepperd's method), w ≥ 0.
pub fn quat_from_mat(m: &[[f64; 3]; 3]) -> Quat {
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        Quat { w: 0.25 * s, x: (m[2][1] - m[1][2]) / s, y: (m[0][2] - m[2][0]) / s, z: (m[1][0] - m[0][1]) / s }
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        Quat { w: (m[2][1] - m[1][2]) / s, x: 0.25 * s, y: (m[0][1] + m[1][0]) / s, z: (m[0][2] + m[2][0]) / s }
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        Quat { w: (m[0][2] - m[2][0]) / s, x: (m[0][1] + m[1][0]) / s, y: 0.25 * s, z: (m[1][2] + m[2][1]) / s }
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        Quat { w: (m[1][0] - m[0][1]) / s, x: (m[0][2] + m[2][0]) / s, y: (m[1][2] + m[2][1]) / s, z: 0.25 * s }
    };
    let q = q.normalized();
    if q.w < 0.0 {
        Quat { w: -q.w, x: -q.x, y: -q.y, z: -q.z }
    } else {
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-9)
    }

    #[test]
    fn yaw_roundtrip_and_rotation() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 2.9] {
            assert!((Quat::from_yaw(yaw).yaw() - yaw).abs() < 1e-12);
        }
        let q = Quat::from_yaw(std::f64::consts::FRAC_PI_2);
        assert!(close(q.rotate([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
    }

    #[test]
    fn pose_inverse_compose_and_matrix() {
        let a = Pose::new(Quat::from_ypr(0.3, 0.1, -0.2), [1.0, 2.0, 3.0]);
        let b = Pose::new(Quat::from_ypr(-1.2, 0.05, 0.02), [-4.0, 0.5, 0.1]);
        let p = [0.7, -2.0, 5.0];
        assert!(close(a.inverse().apply(a.apply(p)), p));
        assert!(close(a.compose(&b).apply(p), a.apply(b.apply(p))));
        let back = Pose::from_matrix4(&a.to_matrix4());
        assert!(close(back.apply(p), a.apply(p)));
        assert!((wrap_angle(3.5) - (3.5 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((wrap_angle(std::f64::consts::PI) + std::f64::consts::PI).abs() < 1e-12);
    }
}
