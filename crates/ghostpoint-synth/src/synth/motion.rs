//! How things move: a speed profile (cruise, then optionally brake to a stop) and a path (a fixed pose,
//! or a lane / walkway followed in road coordinates). Positions are closed-form functions of time, so
//! any frame can be evaluated on its own, and objects that share a lane's profile keep their spacing.
use crate::synth::road::Road;

/// Speed over time (seconds from the scene start): `v0` m/s until `brake_at`, then a constant
/// deceleration `decel` (m/s²) down to a stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedProfile {
    pub v0: f64,
    pub brake_at: f64,
    pub decel: f64,
}

impl SpeedProfile {
    /// Constant speed for the whole scene.
    pub fn constant(v: f64) -> SpeedProfile {
        SpeedProfile { v0: v, brake_at: f64::INFINITY, decel: 1.0 }
    }

    /// Speed at `t`, m/s.
    pub fn speed(&self, t: f64) -> f64 {
        if t <= self.brake_at {
            self.v0
        } else {
            (self.v0 - self.decel * (t - self.brake_at)).max(0.0)
        }
    }

    /// Distance travelled from time 0 to `t`, m.
    pub fn distance(&self, t: f64) -> f64 {
        if t <= self.brake_at {
            return self.v0 * t;
        }
        let cruise = self.v0 * self.brake_at;
        let dt = (t - self.brake_at).min(self.v0 / self.decel);
        cruise + self.v0 * dt - 0.5 * self.decel * dt * dt
    }
}

/// Position and motion on the ground plane at one time (global frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarState {
    pub xy: [f64; 2],
    /// Heading, radians from global +x.
    pub yaw: f64,
    /// Global velocity, m/s.
    pub velocity: [f64; 2],
    /// |velocity|, m/s.
    pub speed: f64,
}

/// The path an object (or the ego vehicle) follows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Path {
    /// Never moves.
    Fixed { xy: [f64; 2], yaw: f64 },
    /// Follows the road at lateral offset `d`, starting at `s0` and moving towards `dir · s`
    /// (`dir` = ±1); faces its direction of travel.
    Road { s0: f64, d: f64, dir: f64, profile: SpeedProfile },
}

impl Path {
    /// State at time `t` (seconds from the scene start).
    pub fn state(&self, road: &Road, t: f64) -> PlanarState {
        match *self {
            Path::Fixed { xy, yaw } => PlanarState { xy, yaw, velocity: [0.0, 0.0], speed: 0.0 },
            Path::Road { s0, d, dir, profile } => {
                let s = s0 + dir * profile.distance(t);
                let heading = road.heading(s);
                let yaw = if dir >= 0.0 { heading } else { crate::geom::transform::wrap_angle(heading + std::f64::consts::PI) };
                let speed = profile.speed(t);
                PlanarState { xy: road.point(s, d), yaw, velocity: [speed * yaw.cos(), speed * yaw.sin()], speed }
            }
        }
    }

    /// Road coordinate `s` at time `t` (for fixed paths: of its position).
    pub fn s_at(&self, road: &Road, t: f64) -> f64 {
        match *self {
            Path::Fixed { xy, .. } => road.to_road(xy[0], xy[1]).0,
            Path::Road { s0, dir, profile, .. } => s0 + dir * profile.distance(t),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn braking_profile_is_continuous_and_stops() {
        let p = SpeedProfile { v0: 10.0, brake_at: 2.0, decel: 4.0 };
        assert_eq!(p.distance(2.0), 20.0);
        assert!((p.distance(2.0 + 1e-6) - 20.0).abs() < 1e-4);
        assert_eq!(p.speed(3.0), 6.0);
        // Stops after 2.5 s of braking, 12.5 m later, and stays there.
        assert!((p.distance(4.5) - 32.5).abs() < 1e-9);
        assert_eq!(p.distance(10.0), p.distance(4.5));
        assert_eq!(p.speed(10.0), 0.0);
        assert_eq!(SpeedProfile::constant(3.0).distance(2.0), 6.0);
    }
}
