//! Oriented 3D boxes. Convention (LiDAR / ego / global frames alike): `center` is the box centre,
//! `size = [l, w, h]` with `l` along the heading, `yaw` about +z from the +x axis. nuScenes stores
//! `size` as `[w, l, h]`; convert with [`Box3d::nuscenes_wlh`] / [`Box3d::from_nuscenes`].
use crate::geom::transform::{Pose, Quat, Vec3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Box3d {
    pub center: Vec3,
    /// [l, w, h] in metres.
    pub size: Vec3,
    /// Heading about +z, radians.
    pub yaw: f64,
    /// Velocity (vx, vy) in m/s in the same frame; NaN when unknown.
    pub velocity: [f64; 2],
}

impl Box3d {
    pub fn new(center: Vec3, size: Vec3, yaw: f64) -> Box3d {
        Box3d { center, size, yaw, velocity: [0.0, 0.0] }
    }

    /// From a nuScenes annotation (translation, size `[w, l, h]`, rotation quaternion).
    pub fn from_nuscenes(translation: Vec3, wlh: Vec3, rotation: Quat) -> Box3d {
        Box3d { center: translation, size: [wlh[1], wlh[0], wlh[2]], yaw: rotation.yaw(), velocity: [f64::NAN; 2] }
    }
    pub fn nuscenes_wlh(&self) -> Vec3 {
        [self.size[1], self.size[0], self.size[2]]
    }
    pub fn volume(&self) -> f64 {
        self.size[0] * self.size[1] * self.size[2]
    }

    /// The 4 BEV corners, counter-clockwise, starting front-left.
    pub fn bev_corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.yaw.sin_cos();
        let (hl, hw) = (0.5 * self.size[0], 0.5 * self.size[1]);
        let local = [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]];
        local.map(|[x, y]| [self.center[0] + c * x - s * y, self.center[1] + s * x + c * y])
    }

    /// Point in box, as nuScenes' `points_in_box`: projections on the box axes within ± half-sizes,
    /// bounds inclusive.
    pub fn contains(&self, p: Vec3) -> bool {
        self.contains_margin(p, 0.0)
    }

    /// Point in the box grown by `margin` metres on every side.
    pub fn contains_margin(&self, p: Vec3, margin: f64) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let d = [p[0] - self.center[0], p[1] - self.center[1], p[2] - self.center[2]];
        let lx = c * d[0] + s * d[1];
        let ly = -s * d[0] + c * d[1];
        lx.abs() <= 0.5 * self.size[0] + margin
            && ly.abs() <= 0.5 * self.size[1] + margin
            && d[2].abs() <= 0.5 * self.size[2] + margin
    }

    /// Express the box in another frame: `pose` maps the box's current frame into the new one.
    pub fn transformed(&self, pose: &Pose) -> Box3d {
        let center = pose.apply(self.center);
        let heading = pose.apply_vec([self.yaw.cos(), self.yaw.sin(), 0.0]);
        let v = pose.apply_vec([self.velocity[0], self.velocity[1], 0.0]);
        Box3d { center, size: self.size, yaw: heading[1].atan2(heading[0]), velocity: [v[0], v[1]] }
    }

    /// Count the points (rows of xyz) inside the box.
    pub fn count_points(&self, xyz: impl Iterator<Item = Vec3>) -> usize {
        let r = 0.5 * (self.size[0] * self.size[0] + self.size[1] * self.size[1] + self.size[2] * self.size[2]).sqrt();
        xyz.filter(|p| {
            let d = [p[0] - self.center[0], p[1] - self.center[1], p[2] - self.center[2]];
            d[0].abs() <= r && d[1].abs() <= r && d[2].abs() <= r && self.contains(*p)
        })
        .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contains_respects_heading_and_is_inclusive() {
        let b = Box3d::new([10.0, 0.0, 1.0], [4.0, 2.0, 2.0], std::f64::consts::FRAC_PI_2);
        assert!(b.contains([10.0, 1.9, 1.0])); // along the heading (now +y), within l/2 = 2
        assert!(!b.contains([11.5, 0.0, 1.0])); // across it, beyond w/2 = 1
        assert!(b.contains([10.0, 2.0, 2.0])); // on the boundary
        let w = Box3d::from_nuscenes([0.0; 3], [2.0, 4.0, 1.5], Quat::from_yaw(0.3));
        assert_eq!(w.size, [4.0, 2.0, 1.5]);
        assert!((w.yaw - 0.3).abs() < 1e-12);
        assert_eq!(w.nuscenes_wlh(), [2.0, 4.0, 1.5]);
    }

    #[test]
    fn transform_moves_center_heading_and_velocity() {
        let mut b = Box3d::new([1.0, 0.0, 0.0], [4.0, 2.0, 1.5], 0.0);
        b.velocity = [1.0, 0.0];
        let pose = Pose::new(Quat::from_yaw(std::f64::consts::FRAC_PI_2), [0.0, 0.0, 1.0]);
        let t = b.transformed(&pose);
        assert!((t.center[0]).abs() < 1e-12 && (t.center[1] - 1.0).abs() < 1e-12 && (t.center[2] - 1.0).abs() < 1e-12);
        assert!((t.yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(t.velocity[0].abs() < 1e-12 && (t.velocity[1] - 1.0).abs() < 1e-12);
    }
}
