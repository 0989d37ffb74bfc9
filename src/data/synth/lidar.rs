//! The spinning LiDAR: nuScenes' HDL-32E geometry (32 beams evenly spaced from -30.67° to +10.67°,
//! ~1,084 azimuth steps a revolution, 70 m range), optional 16-beam mode and per-scene dead beams,
//! and the return model (Gaussian range noise truncated at ±2.5σ, drop-out that grows at grazing
//! incidence and for dark far targets, intensity from reflectivity and incidence). Rays are cast in
//! the global frame against the ground and two BVHs (static stuff, objects of this frame); each ray
//! draws its random numbers from its own stream, and results are collected in firing order, so the
//! output does not depend on the number of threads.
use crate::data::synth::bvh::Bvh;
use crate::data::synth::ground::Ground;
use crate::data::synth::primitives::Surface;
use crate::data::synth::road::Region;
use crate::data::synth::SimPoint;
use crate::geom::transform::{dot, Pose, Vec3};
use crate::util::rng::Rng;
use rayon::prelude::*;

/// Lowest and highest beam elevation of the full sensor, degrees.
pub const ELEVATION_MIN_DEG: f64 = -30.67;
pub const ELEVATION_MAX_DEG: f64 = 10.67;
/// Beams of the full sensor.
pub const FULL_BEAMS: usize = 32;
/// Azimuth steps per revolution (HDL-32E at 20 Hz: ~0.33°).
pub const AZIMUTH_STEPS: usize = 1084;
/// Maximum range, m.
pub const MAX_RANGE_M: f64 = 70.0;
/// Returns closer than this (the ego vehicle's own body) are discarded, m.
pub const MIN_RANGE_M: f64 = 1.0;
/// Range noise standard deviation, m.
pub const RANGE_SIGMA_M: f64 = 0.02;
/// Base probability that a return is lost.
const BASE_DROPOUT: f64 = 0.01;

/// One laser of the sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beam {
    /// Ring index reported with the points (0 = lowest beam of this sensor).
    pub ring: u8,
    /// Elevation, radians.
    pub elevation: f64,
}

/// A configured sensor for one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    /// Working beams, bottom to top.
    pub beams: Vec<Beam>,
    pub azimuth_steps: usize,
}

/// Elevation of beam `i` of the full 32-beam sensor, degrees.
pub fn full_elevation_deg(i: usize) -> f64 {
    ELEVATION_MIN_DEG + (ELEVATION_MAX_DEG - ELEVATION_MIN_DEG) * i as f64 / (FULL_BEAMS - 1) as f64
}

impl Sensor {
    /// `beams` = 32 (full) or 16 (every other beam of the full sensor, rings renumbered 0..15); each
    /// beam is dead for the whole scene with probability `beam_drop` (its ring is then missing).
    pub fn new(beams: usize, beam_drop: f64, azimuth_steps: usize, rng: &mut Rng) -> Sensor {
        let stride = if beams == 16 { 2 } else { 1 };
        let mut out = Vec::new();
        for (ring, i) in (0..FULL_BEAMS).step_by(stride).enumerate() {
            let dead = rng.bernoulli(beam_drop);
            if !dead {
                out.push(Beam { ring: ring as u8, elevation: full_elevation_deg(i).to_radians() });
            }
        }
        Sensor { beams: out, azimuth_steps: azimuth_steps.max(1) }
    }
}

/// What a ray meets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldHit {
    pub t: f64,
    pub normal: Vec3,
    pub surface: Surface,
}

/// Everything a ray can hit at one time.
pub struct FrameWorld<'a> {
    pub ground: &'a Ground,
    pub statics: &'a Bvh,
    pub dynamic: &'a Bvh,
}

fn ground_surface(region: Region, marking: bool) -> Surface {
    let reflectivity = match region {
        Region::Road if marking => 0.45,
        Region::Road => 0.07,
        Region::Sidewalk => 0.13,
        Region::Terrain => 0.1,
    };
    Surface { category: region.category(), instance: 0, reflectivity, free_path: 0.0 }
}

impl FrameWorld<'_> {
    /// Nearest hit of the ray `o + t d` (`d` unit) with `t ∈ (t_min, t_max)`.
    pub fn cast(&self, o: Vec3, d: Vec3, t_min: f64, t_max: f64) -> Option<WorldHit> {
        let mut best: Option<WorldHit> = None;
        let mut t_best = t_max;
        for bvh in [self.statics, self.dynamic] {
            if let Some(h) = bvh.cast(o, d, t_min, t_best) {
                t_best = h.hit.t;
                best = Some(WorldHit { t: h.hit.t, normal: h.hit.normal, surface: bvh.primitives()[h.prim].surface });
            }
        }
        // The ground last: its march is the costliest part and stops at the nearest solid hit.
        if let Some(g) = self.ground.intersect(o, d, t_min, t_best) {
            if g.t < t_best {
                best = Some(WorldHit { t: g.t, normal: g.normal, surface: ground_surface(g.region, g.marking) });
            }
        }
        best
    }
}

/// Simulate one revolution from `sensor_pose` (sensor → global). `seed` selects this sweep's random
/// stream. Points are in the sensor frame, in firing order (azimuth-major, beams bottom to top).
pub fn sweep(sensor: &Sensor, world: &FrameWorld, sensor_pose: &Pose, seed: u64) -> Vec<SimPoint> {
    let phase = Rng::new(seed).uniform() * std::f64::consts::TAU;
    let rot = sensor_pose.rotation.to_mat();
    let origin = sensor_pose.translation;
    let trig: Vec<(f64, f64)> = sensor.beams.iter().map(|b| b.elevation.sin_cos()).collect();
    let n_az = sensor.azimuth_steps;
    let columns: Vec<Vec<SimPoint>> = (0..n_az)
        .into_par_iter()
        .map(|a| {
            let az = phase + std::f64::consts::TAU * a as f64 / n_az as f64;
            let (sa, ca) = az.sin_cos();
            let mut col = Vec::with_capacity(sensor.beams.len());
            for (bi, (beam, &(se, ce))) in sensor.beams.iter().zip(&trig).enumerate() {
                let local = [ce * ca, ce * sa, se];
                let d = crate::geom::transform::mat_vec(&rot, local);
                let mut rng = Rng::derived(seed, &[a as u64, bi as u64]);
                let Some(hit) = trace(world, origin, d, &mut rng) else { continue };
                if let Some(p) = make_return(&hit, d, local, beam.ring, &mut rng) {
                    col.push(p);
                }
            }
            col
        })
        .collect();
    columns.into_iter().flatten().collect()
}

/// The surface a laser returns from. Foliage is porous: the laser goes an exponentially distributed
/// depth (mean `free_path`) into it and returns from there, unless that depth takes it out of the
/// volume, in which case it goes on to whatever is behind.
fn trace(world: &FrameWorld, o: Vec3, d: Vec3, rng: &mut Rng) -> Option<WorldHit> {
    let mut hit = world.cast(o, d, MIN_RANGE_M, MAX_RANGE_M)?;
    for _ in 0..4 {
        if hit.surface.free_path <= 0.0 {
            return Some(hit);
        }
        let depth = -(hit.surface.free_path as f64) * (1.0 - rng.uniform()).ln();
        let probe = hit.t + depth;
        match world.cast(o, d, probe, MAX_RANGE_M) {
            // The next surface is the volume's own exit face: the laser stopped inside the foliage.
            Some(next) if next.surface == hit.surface && dot(next.normal, d) > 0.0 => return Some(WorldHit { t: probe, ..hit }),
            Some(next) => hit = next,
            None => return None,
        }
    }
    Some(hit)
}

/// Apply drop-out, range noise and the intensity model to a hit.
fn make_return(hit: &WorldHit, d: Vec3, local_dir: Vec3, ring: u8, rng: &mut Rng) -> Option<SimPoint> {
    let cos_inc = dot(hit.normal, d).abs().min(1.0);
    let rho = hit.surface.reflectivity as f64;
    let far = hit.t / MAX_RANGE_M;
    let p_drop = BASE_DROPOUT + 0.15 * (1.0 - cos_inc).powi(4) + 0.3 * far * far * (1.0 - (4.0 * rho).min(1.0));
    if rng.bernoulli(p_drop.min(0.95)) {
        return None;
    }
    let noise = (RANGE_SIGMA_M * rng.normal()).clamp(-2.5 * RANGE_SIGMA_M, 2.5 * RANGE_SIGMA_M);
    let r = hit.t + noise;
    if !(MIN_RANGE_M..=MAX_RANGE_M).contains(&r) {
        return None;
    }
    let intensity = (255.0 * rho * (0.2 + 0.8 * cos_inc) + 1.5 * rng.normal()).round().clamp(0.0, 255.0);
    Some(SimPoint {
        xyz: [(local_dir[0] * r) as f32, (local_dir[1] * r) as f32, (local_dir[2] * r) as f32],
        intensity: intensity as f32,
        ring,
        category: hit.surface.category,
        instance: hit.surface.instance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beam_table_matches_the_hdl32e() {
        let s = Sensor::new(32, 0.0, AZIMUTH_STEPS, &mut Rng::new(0));
        assert_eq!(s.beams.len(), 32);
        assert!((s.beams[0].elevation.to_degrees() + 30.67).abs() < 1e-9);
        assert!((s.beams[31].elevation.to_degrees() - 10.67).abs() < 1e-9);
        let step = s.beams[1].elevation.to_degrees() - s.beams[0].elevation.to_degrees();
        assert!((step - 1.3335).abs() < 1e-3, "spacing {step}");
        let half = Sensor::new(16, 0.0, AZIMUTH_STEPS, &mut Rng::new(0));
        assert_eq!(half.beams.len(), 16);
        assert_eq!(half.beams[15].ring, 15);
        assert!((half.beams[1].elevation - s.beams[2].elevation).abs() < 1e-12);
    }
}
