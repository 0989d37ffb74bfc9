//! Scene layout: the street, the ground, the static "stuff" (buildings, walls, hedges, poles, signs,
//! trees) as primitives in a BVH, the ego path and the objects (from [`crate::synth::traffic`]).
//! Everything is drawn from `Rng::derived(seed, [scene index, stream])`, so a scene's layout depends
//! only on (config, index) and can be rebuilt at any time (e.g. for `truth_surface`).
use crate::data::classes::category_index;
use crate::synth::bvh::Bvh;
use crate::synth::ground::Ground;
use crate::synth::motion::{Path, SpeedProfile};
use crate::synth::objects::ObjectModel;
use crate::synth::primitives::{frame_with_z, rot_z, Primitive, Shape, Surface, IDENTITY};
use crate::synth::road::{side_sign, Road};
use crate::synth::traffic;
use crate::synth::{Occlusion, SynthConfig};
use crate::geom::transform::Vec3;
use crate::util::rng::Rng;

/// Each scene's world sits this far (metres, along global x) from the previous one.
pub const SCENE_SPACING_M: f64 = 2000.0;
/// Static world margin beyond the ego path on each end, m.
const WORLD_MARGIN_M: f64 = 110.0;

/// RNG stream ids (second derivation level, after the scene index).
pub(crate) mod stream {
    pub const ROAD: u64 = 1;
    pub const GROUND: u64 = 2;
    pub const EGO: u64 = 3;
    pub const STATIC: u64 = 4;
    pub const TRAFFIC: u64 = 5;
    pub const SENSOR: u64 = 6;
    pub const SWEEP: u64 = 7;
    /// World version 2: spurious (noise) returns.
    pub const NOISE: u64 = 8;
    /// World version 2: which terrain blocks are paved forecourts (flat.other).
    pub const FORECOURT: u64 = 9;
}

/// How an object's nuScenes attribute is decided at each time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AttrRule {
    /// `vehicle.parked` always.
    Parked,
    /// `vehicle.moving` while faster than 0.2 m/s, else `vehicle.stopped`.
    Driven,
    /// `cycle.with_rider` / `cycle.without_rider`.
    Cycle,
    /// `pedestrian.moving` / `pedestrian.standing` / `pedestrian.sitting_lying_down`.
    Pedestrian,
    /// No attribute (cones, barriers).
    None,
}

/// One object of the world: its shape recipe and its motion.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldObject {
    pub model: ObjectModel,
    pub path: Path,
    pub attr: AttrRule,
}

/// The parts of a street side the layout shares with the traffic generator.
#[derive(Debug, Clone, PartialEq)]
pub struct SideSpots {
    /// `s` intervals of the furniture strip (near the curb) still free for parked cycles.
    pub free_furniture: Vec<(f64, f64)>,
    /// Parking lots behind the sidewalk: (s_lo, s_hi, d of the lot centre line).
    pub lots: Vec<(f64, f64, f64)>,
}

/// A generated scene world.
#[derive(Debug, Clone)]
pub struct Layout {
    pub ground: Ground,
    pub statics: Bvh,
    pub objects: Vec<WorldObject>,
    pub ego: Path,
    /// Static world extent in road `s`, m.
    pub s_range: (f64, f64),
    /// Lateral extent of the static world (|d| below this), m.
    pub d_extent: f64,
    /// Scene length, seconds.
    pub duration: f64,
}

impl Layout {
    pub fn road(&self) -> &Road {
        &self.ground.road
    }
}

fn stuff(name: &str, reflectivity: f64) -> Surface {
    Surface { category: category_index(name).unwrap_or(0), instance: 0, reflectivity: reflectivity as f32, free_path: 0.0 }
}

/// Foliage: lasers enter it and return from a random depth (mean `free_path` m) or pass through.
fn foliage(reflectivity: f64, free_path: f32) -> Surface {
    Surface { free_path, ..stuff("static.vegetation", reflectivity) }
}

/// Scene length in seconds (rounded to whole keyframe periods, at least one).
pub fn scene_duration(cfg: &SynthConfig) -> f64 {
    (cfg.scene_seconds * 2.0).round().max(1.0) * 0.5
}

/// Generate the world of scene `index`.
pub fn generate(cfg: &SynthConfig, index: usize) -> Layout {
    let heavy = matches!(cfg.occlusion, Occlusion::Heavy);
    let seed = cfg.seed;
    let idx = index as u64;
    let duration = scene_duration(cfg);

    // The street.
    let mut rng = Rng::derived(seed, &[idx, stream::ROAD]);
    let lanes_per_dir = if rng.bernoulli(0.45) { 2 } else { 1 };
    let road = Road {
        origin: [index as f64 * SCENE_SPACING_M, 0.0],
        curve_amp: if rng.bernoulli(0.3) { 0.0 } else { rng.range(1.0, 8.0) },
        curve_len: rng.range(250.0, 600.0),
        curve_phase: rng.range(0.0, std::f64::consts::TAU),
        lanes_per_dir,
        lane_w: rng.range(3.2, 3.7),
        parking_w: rng.range(2.2, 2.6),
        sidewalk_w: [rng.range(3.0, 5.5), rng.range(3.0, 5.5)],
        curb_h: rng.range(0.12, 0.18),
        cross: None,
    };
    let ground = Ground::random(&mut Rng::derived(seed, &[idx, stream::GROUND]), road.clone());

    // The ego vehicle: right-hand lane of the +s direction.
    let mut rng = Rng::derived(seed, &[idx, stream::EGO]);
    let lane = rng.below(lanes_per_dir as u64) as usize;
    let v = if rng.bernoulli(0.1) { 0.0 } else { rng.range(3.0, 12.0) };
    let profile = if v > 0.0 && rng.bernoulli(0.2) {
        SpeedProfile { v0: v, brake_at: rng.range(0.5 * duration, duration), decel: rng.range(1.5, 3.5) }
    } else {
        SpeedProfile::constant(v)
    };
    let ego = Path::Road { s0: 0.0, d: road.lane_d(1.0, lane), dir: 1.0, profile };
    let s_end = profile.distance(duration);
    let s_range = (-WORLD_MARGIN_M, s_end + WORLD_MARGIN_M);

    // A cross street somewhere along the drive, half of the time.
    let mut road = road;
    if rng.bernoulli(0.5) {
        road.cross = Some((rng.range(-40.0, s_end + 40.0), rng.range(4.0, 6.0)));
    }
    let ground = ground.with_road(road);

    let mut prims = Vec::new();
    let mut spots =
        [SideSpots { free_furniture: Vec::new(), lots: Vec::new() }, SideSpots { free_furniture: Vec::new(), lots: Vec::new() }];
    let mut srng = Rng::derived(seed, &[idx, stream::STATIC]);
    let mut d_extent: f64 = 0.0;
    for (side, spot) in spots.iter_mut().enumerate() {
        d_extent = d_extent.max(build_side(&mut srng, &ground, side, s_range, heavy, &mut prims, spot));
    }
    let statics = Bvh::build(prims);

    let mut trng = Rng::derived(seed, &[idx, stream::TRAFFIC]);
    let objects = traffic::populate(&mut trng, &ground.road, &ego, lane, s_range, duration, heavy, &spots);
    Layout { ground, statics, objects, ego, s_range, d_extent: d_extent + 5.0, duration }
}

/// Static stuff of one street side; returns the largest |d| used.
fn build_side(
    rng: &mut Rng,
    ground: &Ground,
    side: usize,
    s_range: (f64, f64),
    heavy: bool,
    out: &mut Vec<Primitive>,
    spots: &mut SideSpots,
) -> f64 {
    let road = &ground.road;
    let sg = side_sign(side);
    let curb = road.half_width();
    let outer = curb + road.sidewalk_w[side];
    let on_cross = |s0: f64, s1: f64| road.cross.is_some_and(|(c, hw)| s1 > c - hw - 1.0 && s0 < c + hw + 1.0);
    let z_at = |s: f64, d: f64| {
        let p = road.point(s, d);
        ground.height(p[0], p[1])
    };
    let mut d_max = outer;

    // Buildings set back from the sidewalk, with gaps that hold walls, lots or trees.
    let setback = if rng.bernoulli(0.4) { 0.0 } else { rng.range(1.0, 6.0) };
    let mut s = s_range.0;
    while s < s_range.1 {
        let len = rng.range(8.0, 35.0);
        let (s0, s1) = (s, s + len);
        if !on_cross(s0, s1) {
            let depth = rng.range(8.0, 20.0);
            let height = if rng.bernoulli(0.3) { rng.range(14.0, 30.0) } else { rng.range(5.0, 15.0) };
            let dc = sg * (outer + setback + 0.5 * depth);
            let sc = 0.5 * (s0 + s1);
            let z0 = z_at(sc, dc) - 1.5;
            let p = road.point(sc, dc);
            out.push(Primitive::new(
                Shape::Cuboid { half: [0.5 * len, 0.5 * depth, 0.5 * (height + 1.5)] },
                rot_z(road.heading(sc)),
                [p[0], p[1], z0 + 0.5 * (height + 1.5)],
                stuff("static.manmade", rng.range(0.12, 0.35)),
            ));
            d_max = d_max.max(outer + setback + depth);
        }
        // The gap after the building.
        let gap = if rng.bernoulli(0.25) { rng.range(12.0, 25.0) } else { rng.range(0.0, 6.0) };
        let (g0, g1) = (s1, s1 + gap);
        if gap > 11.0 && !on_cross(g0, g1) && rng.bernoulli(if heavy { 0.8 } else { 0.5 }) {
            // A parking lot behind the sidewalk; a wall in front hides it (always in heavy mode).
            spots.lots.push((g0 + 1.0, g1 - 1.0, sg * (outer + 3.5)));
            if heavy || rng.bernoulli(0.35) {
                let h = rng.range(1.2, 2.2);
                wall(rng, road, &z_at, (g0 + 0.5, g1 - 0.5), sg * (outer + 0.3), h, out);
            }
        } else if gap > 3.0 && !on_cross(g0, g1) && rng.bernoulli(if heavy { 0.6 } else { 0.3 }) {
            let h = rng.range(0.8, 2.0);
            wall(rng, road, &z_at, (g0, g1), sg * (outer + 0.2), h, out);
        }
        s = g1;
    }

    // Trees on the terrain strip in front of the buildings.
    if setback > 2.5 {
        let mut s = s_range.0 + rng.range(0.0, 10.0);
        while s < s_range.1 {
            let in_lot = spots.lots.iter().any(|&(a, b, _)| s > a - 3.0 && s < b + 3.0);
            if !on_cross(s - 2.0, s + 2.0) && !in_lot {
                let d = sg * (outer + 0.5 * setback);
                tree(rng, road, &z_at, s, d, (0.5 * setback).min(3.0), out);
            }
            s += if heavy { rng.range(6.0, 12.0) } else { rng.range(10.0, 25.0) };
        }
    }

    // The furniture strip along the curb: lamp posts, signs, trees, hedges; free stretches are kept for
    // parked cycles.
    let d_strip = sg * (curb + 0.6);
    let mut s = s_range.0 + rng.range(0.0, 5.0);
    while s < s_range.1 {
        let gap = if heavy { rng.range(3.0, 9.0) } else { rng.range(5.0, 13.0) };
        if on_cross(s - 2.0, s + 2.0) {
            s += gap;
            continue;
        }
        let pick = rng.uniform();
        let used = if pick < 0.25 {
            lamp_post(rng, road, &z_at, s, d_strip, out);
            0.5
        } else if pick < 0.37 {
            sign_post(rng, road, &z_at, s, d_strip, out);
            0.5
        } else if pick < 0.75 {
            tree(rng, road, &z_at, s, d_strip, 1.6, out);
            1.0
        } else if pick < 0.85 || (heavy && pick < 0.95) {
            let len = rng.range(2.0, 7.0);
            hedge(rng, road, &z_at, (s, s + len), d_strip, out);
            len
        } else {
            0.0
        };
        let next = s + used + gap;
        if next - (s + used) > 3.0 {
            spots.free_furniture.push((s + used + 0.8, next - 0.8));
        }
        s = next;
    }
    d_max
}

type ZAt<'a> = dyn Fn(f64, f64) -> f64 + 'a;

/// A straight wall along the road from `s.0` to `s.1` at lateral offset `d`.
fn wall(rng: &mut Rng, road: &Road, z_at: &ZAt, s: (f64, f64), d: f64, height: f64, out: &mut Vec<Primitive>) {
    let sc = 0.5 * (s.0 + s.1);
    let p = road.point(sc, d);
    let z0 = z_at(sc, d) - 0.5;
    let half = [0.5 * (s.1 - s.0), rng.range(0.1, 0.15), 0.5 * (height + 0.5)];
    out.push(Primitive::new(
        Shape::Cuboid { half },
        rot_z(road.heading(sc)),
        [p[0], p[1], z0 + half[2]],
        stuff("static.manmade", rng.range(0.15, 0.3)),
    ));
}

fn hedge(rng: &mut Rng, road: &Road, z_at: &ZAt, s: (f64, f64), d: f64, out: &mut Vec<Primitive>) {
    let sc = 0.5 * (s.0 + s.1);
    let p = road.point(sc, d);
    let h = rng.range(0.6, 1.3);
    let z0 = z_at(sc, d) - 0.3;
    let half = [0.5 * (s.1 - s.0), 0.35, 0.5 * (h + 0.3)];
    out.push(Primitive::new(
        Shape::Cuboid { half },
        rot_z(road.heading(sc)),
        [p[0], p[1], z0 + half[2]],
        foliage(rng.range(0.1, 0.2), 0.5),
    ));
}

/// A tree: trunk cylinder and an ellipsoidal crown of horizontal radius up to `max_r`.
fn tree(rng: &mut Rng, road: &Road, z_at: &ZAt, s: f64, d: f64, max_r: f64, out: &mut Vec<Primitive>) {
    let p = road.point(s, d);
    let z0 = z_at(s, d);
    let trunk_h = rng.range(2.8, 4.5);
    let r_trunk = rng.range(0.12, 0.25);
    out.push(Primitive::new(
        Shape::Cylinder { radius: r_trunk, half_len: 0.5 * (trunk_h + 0.3) },
        IDENTITY,
        [p[0], p[1], z0 - 0.3 + 0.5 * (trunk_h + 0.3)],
        stuff("static.vegetation", rng.range(0.1, 0.16)),
    ));
    let rh = rng.range(1.2, max_r.max(1.3));
    // Crown bottom at least 2.2 m up, above pedestrians' heads.
    let rz = rng.range(1.2, (2.0 * (trunk_h - 2.2)).clamp(1.3, 3.0));
    out.push(Primitive::new(
        Shape::Ellipsoid { radii: [rh, rh * rng.range(0.85, 1.0), rz] },
        rot_z(rng.range(0.0, std::f64::consts::PI)),
        [p[0], p[1], z0 + trunk_h + 0.5 * rz],
        foliage(rng.range(0.12, 0.25), 1.2),
    ));
}

/// A street lamp: pole and an arm reaching over the road.
fn lamp_post(rng: &mut Rng, road: &Road, z_at: &ZAt, s: f64, d: f64, out: &mut Vec<Primitive>) {
    let p = road.point(s, d);
    let z0 = z_at(s, d);
    let h = rng.range(6.0, 9.0);
    let metal = stuff("static.manmade", rng.range(0.2, 0.35));
    out.push(Primitive::new(
        Shape::Cylinder { radius: rng.range(0.08, 0.13), half_len: 0.5 * h },
        IDENTITY,
        [p[0], p[1], z0 + 0.5 * h],
        metal,
    ));
    let arm = rng.range(1.0, 2.5);
    let toward_road = -d.signum();
    let q = road.point(s, d + toward_road * 0.5 * arm);
    let heading = road.heading(s);
    let axis = [-heading.sin() * toward_road, heading.cos() * toward_road, 0.0];
    out.push(Primitive::new(
        Shape::Cylinder { radius: 0.06, half_len: 0.5 * arm },
        frame_with_z(axis),
        [q[0], q[1], z0 + h - 0.2],
        metal,
    ));
}

/// A traffic sign: thin pole with a retro-reflective plate.
fn sign_post(rng: &mut Rng, road: &Road, z_at: &ZAt, s: f64, d: f64, out: &mut Vec<Primitive>) {
    let p = road.point(s, d);
    let z0 = z_at(s, d);
    let h = rng.range(2.2, 3.0);
    out.push(Primitive::new(
        Shape::Cylinder { radius: 0.04, half_len: 0.5 * h },
        IDENTITY,
        [p[0], p[1], z0 + 0.5 * h],
        stuff("static.manmade", 0.3),
    ));
    let yaw = road.heading(s) + if d > 0.0 { std::f64::consts::PI } else { 0.0 };
    let plate: Vec3 = [p[0], p[1], z0 + h - 0.35];
    out.push(Primitive::new(Shape::Cuboid { half: [0.02, 0.35, 0.35] }, rot_z(yaw), plate, stuff("static.manmade", 0.9)));
}
