//! World version 2 ([`super::SynthConfig::world_version`]): what real nuScenes labels have and
//! version 1 lacks (issue 15's audit of the v1 tree with the devkit):
//!
//! * **flat.other**: paved forecourts. The terrain within [`FORECOURT_DEPTH_M`] beyond a sidewalk,
//!   along 2 of every 5 street blocks of [`FORECOURT_BLOCK_M`] (drawn per block and side), is
//!   labelled `flat.other` (challenge class other_flat) instead of `flat.terrain`. The geometry is
//!   unchanged.
//! * **noise** (HDL-32E sweeps): spurious returns (dust, multipath), [`NOISE_SHARE`] of each sweep's points, in
//!   firings of working beams at random azimuths, at ranges 1.5–30 m biased to short ones, of low
//!   intensity, labelled `noise` (ignore in the challenges).
//! * **void in box overlaps**: a return inside the boxes of two or more objects gets instance 0 (its
//!   category kept), as nuScenes-panoptic leaves such points without an instance; it is then not
//!   counted in the object's `num_lidar_pts`.
//!
//! Version 1 is untouched: its worlds stay bit-identical.
use super::lidar::Beam;
use super::road::{Region, Road};
use super::scene::Placed;
use super::world::{stream, Layout};
use super::{SimPoint, SynthConfig};
use crate::data::classes::category_index;
use crate::geom::transform::Pose;
use crate::util::rng::Rng;

/// Depth of a forecourt beyond the sidewalk's outer edge, m.
pub const FORECOURT_DEPTH_M: f64 = 10.0;
/// Length of a street block for the forecourt draw, m.
pub const FORECOURT_BLOCK_M: f64 = 18.0;
/// Share of a sweep's returns added as noise.
pub const NOISE_SHARE: f64 = 0.004;

/// Apply the version-2 rules to one sweep's points (sensor frame at `sensor_pose`). `noise_beams`:
/// the HDL-32E's working beams to add noise returns on; None for the TOP laser, whose returns fill a
/// range image cell by cell (a noise return would take a real one's cell).
#[allow(clippy::too_many_arguments)]
pub fn refine_sweep(
    cfg: &SynthConfig,
    layout: &Layout,
    scene: u64,
    frame: u64,
    sensor_pose: &Pose,
    placed: &[Placed],
    noise_beams: Option<&[Beam]>,
    points: &mut Vec<SimPoint>,
) {
    forecourts(cfg, layout.road(), scene, sensor_pose, points);
    void_in_overlaps(placed, sensor_pose, points);
    if let Some(beams) = noise_beams {
        add_noise(cfg, scene, frame, beams, points);
    }
}

/// Whether road coordinates `(s, d)` on terrain lie in a forecourt of this scene.
pub fn is_forecourt(cfg: &SynthConfig, road: &Road, scene: u64, s: f64, d: f64) -> bool {
    forecourt_block(road, s, d).is_some_and(|(block, side)| forecourt_drawn(cfg, scene, block, side))
}

/// The (street block, side) whose forecourt strip holds `(s, d)` (terrain within
/// `FORECOURT_DEPTH_M` beyond the sidewalk), or `None`.
fn forecourt_block(road: &Road, s: f64, d: f64) -> Option<(i64, usize)> {
    if road.region_sd(s, d) != Region::Terrain {
        return None;
    }
    let side = usize::from(d > 0.0);
    let outer = road.half_width() + road.sidewalk_w[side];
    if d.abs() > outer + FORECOURT_DEPTH_M {
        return None;
    }
    Some(((s / FORECOURT_BLOCK_M).floor() as i64, side))
}

/// Whether the strip of (`block`, `side`) is paved in this scene (2 in 5).
fn forecourt_drawn(cfg: &SynthConfig, scene: u64, block: i64, side: usize) -> bool {
    Rng::derived(cfg.seed, &[scene, stream::FORECOURT, block as u64, side as u64]).uniform() < 0.4
}

fn forecourts(cfg: &SynthConfig, road: &Road, scene: u64, sensor_pose: &Pose, points: &mut [SimPoint]) {
    let (terrain, other) = (category_index("flat.terrain"), category_index("flat.other"));
    let (Some(terrain), Some(other)) = (terrain, other) else { return };
    // One draw a strip, not a point (a sweep's terrain returns fall in a handful of strips).
    let mut drawn = std::collections::HashMap::new();
    for p in points.iter_mut().filter(|p| p.category == terrain) {
        let g = sensor_pose.apply([p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64]);
        let (s, d) = road.to_road(g[0], g[1]);
        let Some(key) = forecourt_block(road, s, d) else { continue };
        if *drawn.entry(key).or_insert_with(|| forecourt_drawn(cfg, scene, key.0, key.1)) {
            p.category = other;
        }
    }
}

fn void_in_overlaps(placed: &[Placed], sensor_pose: &Pose, points: &mut [SimPoint]) {
    if placed.len() < 2 {
        return;
    }
    for p in points.iter_mut().filter(|p| p.instance > 0) {
        let g = sensor_pose.apply([p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64]);
        let inside = placed.iter().filter(|o| o.bbox.contains(g)).take(2).count();
        if inside >= 2 {
            p.instance = 0;
        }
    }
}

fn add_noise(cfg: &SynthConfig, scene: u64, frame: u64, beams: &[Beam], points: &mut Vec<SimPoint>) {
    if beams.is_empty() {
        return;
    }
    let mut rng = Rng::derived(cfg.seed, &[scene, stream::NOISE, frame]);
    let n = (points.len() as f64 * NOISE_SHARE).round() as usize;
    let noise = category_index("noise").unwrap_or(0);
    for _ in 0..n {
        // A firing of a working beam, returned early by dust or multipath.
        let beam = &beams[rng.below(beams.len() as u64) as usize];
        let az = rng.uniform() * std::f64::consts::TAU;
        let u = rng.uniform();
        let r = 1.5 + 28.5 * u * u;
        let (se, ce) = beam.elevation.sin_cos();
        let dir = [ce * az.cos(), ce * az.sin(), se];
        points.push(SimPoint {
            xyz: [(dir[0] * r) as f32, (dir[1] * r) as f32, (dir[2] * r) as f32],
            intensity: rng.below(9) as f32,
            ring: beam.ring,
            category: noise,
            instance: 0,
            column: 0,
            range: r as f32,
            elongation: 0.0,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::boxes::Box3d;

    fn placed(center: [f64; 3], size: [f64; 3]) -> Placed {
        Placed { object: 0, bbox: Box3d { center, size, yaw: 0.0, velocity: [0.0; 2] }, speed: 0.0, prims: 0..0 }
    }

    fn point(x: f32, instance: u32) -> SimPoint {
        SimPoint { xyz: [x, 0.0, 0.0], intensity: 0.0, ring: 0, category: 17, instance, column: 0, range: x, elongation: 0.0 }
    }

    /// Boxes 4 m long centred at x = 0 and x = 3 overlap on x ∈ [1, 2]: a return there loses its
    /// instance, one in a single box keeps it (identity sensor pose).
    #[test]
    fn returns_in_two_boxes_lose_their_instance() {
        let boxes = [placed([0.0, 0.0, 0.0], [4.0, 2.0, 2.0]), placed([3.0, 0.0, 0.0], [4.0, 2.0, 2.0])];
        let mut pts = vec![point(-1.5, 1), point(1.5, 1), point(1.5, 2), point(4.5, 2)];
        void_in_overlaps(&boxes, &Pose::IDENTITY, &mut pts);
        assert_eq!(pts.iter().map(|p| p.instance).collect::<Vec<_>>(), vec![1, 0, 0, 2]);
        assert!(pts.iter().all(|p| p.category == 17));
    }
}
