//! The objects of a scene and how they move: traffic in the driving lanes (each lane shares one speed
//! profile, so vehicles keep their spacing and never collide; the ego lane uses the ego's profile),
//! parked rows in the parking lanes, road works (barriers, cones, workers), parking lots behind the
//! sidewalk (one may be a construction site), parked cycles in the furniture strip, and pedestrians
//! walking in sidewalk sub-lanes, standing or sitting along the facades. `heavy` occlusion packs the
//! parked rows and puts pedestrians in groups.
use crate::data::classes::DetClass;
use crate::synth::motion::{Path, SpeedProfile};
use crate::synth::objects::{default_category, sample_model, ObjectModel, Posture};
use crate::synth::road::{side_sign, Road};
use crate::synth::world::{AttrRule, SideSpots, WorldObject};
use crate::util::rng::Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// Half length of the ego vehicle's free zone in its own lane (ego length / 2 + margin), m.
const EGO_CLEAR_M: f64 = 9.0;

struct Ctx<'a> {
    rng: &'a mut Rng,
    road: &'a Road,
    out: Vec<WorldObject>,
}

impl Ctx<'_> {
    fn model(&mut self, kind: DetClass, category: &'static str, rider: bool, posture: Posture) -> ObjectModel {
        sample_model(self.rng, kind, category, rider, posture)
    }
    /// A static object at road coordinates, heading `yaw_rel` relative to the road direction.
    fn fixed(&mut self, model: ObjectModel, s: f64, d: f64, yaw_rel: f64, attr: AttrRule) {
        let xy = self.road.point(s, d);
        let yaw = crate::geom::transform::wrap_angle(self.road.heading(s) + yaw_rel);
        self.out.push(WorldObject { model, path: Path::Fixed { xy, yaw }, attr });
    }
    fn moving(&mut self, model: ObjectModel, s0: f64, d: f64, dir: f64, profile: SpeedProfile, attr: AttrRule) {
        self.out.push(WorldObject { model, path: Path::Road { s0, d, dir, profile }, attr });
    }
}

fn pick_kind(rng: &mut Rng, table: &[(DetClass, f64)]) -> DetClass {
    let w: Vec<f64> = table.iter().map(|t| t.1).collect();
    table[rng.weighted(&w)].0
}

fn pedestrian_category(rng: &mut Rng) -> &'static str {
    let u = rng.uniform();
    if u < 0.86 {
        "human.pedestrian.adult"
    } else if u < 0.95 {
        "human.pedestrian.child"
    } else if u < 0.98 {
        "human.pedestrian.police_officer"
    } else {
        "human.pedestrian.construction_worker"
    }
}

fn cycle_attr(kind: DetClass, parked: bool) -> AttrRule {
    match kind {
        DetClass::Bicycle | DetClass::Motorcycle => AttrRule::Cycle,
        _ if parked => AttrRule::Parked,
        _ => AttrRule::Driven,
    }
}

/// All objects of a scene.
#[allow(clippy::too_many_arguments)]
pub fn populate(
    rng: &mut Rng,
    road: &Road,
    ego: &Path,
    ego_lane: usize,
    s_range: (f64, f64),
    duration: f64,
    heavy: bool,
    spots: &[SideSpots; 2],
) -> Vec<WorldObject> {
    let mut c = Ctx { rng, road, out: Vec::new() };
    let ego_profile = match ego {
        Path::Road { profile, .. } => *profile,
        Path::Fixed { .. } => SpeedProfile::constant(0.0),
    };
    let cross_block = |s0: f64, s1: f64| road.cross.is_some_and(|(cs, hw)| s1 > cs - hw - 2.0 && s0 < cs + hw + 2.0);

    // Road works in one parking lane (barriers along the lane edge, cones, workers).
    let works = if c.rng.bernoulli(if heavy { 0.6 } else { 0.4 }) {
        let side = c.rng.below(2) as usize;
        let s0 = c.rng.range(-20.0, (s_range.1 - 110.0).max(0.0) + 30.0);
        let s1 = s0 + c.rng.range(15.0, 35.0);
        // Not across the mouth of the cross street (cones on the taper need 5 m either side).
        (!cross_block(s0 - 5.0, s1 + 5.0)).then_some((side, s0, s1))
    } else {
        None
    };

    // Driving lanes.
    for dir in [1.0, -1.0] {
        for k in 0..road.lanes_per_dir {
            let is_ego_lane = dir > 0.0 && k == ego_lane;
            let profile = if is_ego_lane {
                ego_profile
            } else if c.rng.bernoulli(0.12) {
                SpeedProfile::constant(0.0)
            } else {
                let v = c.rng.range(3.0, 14.0);
                if c.rng.bernoulli(0.2) {
                    SpeedProfile { v0: v, brake_at: c.rng.range(0.0, duration), decel: c.rng.range(1.5, 4.0) }
                } else {
                    SpeedProfile::constant(v)
                }
            };
            let slow = profile.v0 < 7.0;
            let reach = profile.v0 * duration;
            let mut s = s_range.0 - reach + c.rng.range(0.0, 15.0);
            let d_lane = road.lane_d(dir, k);
            let table = lane_kinds(slow);
            while s < s_range.1 + reach {
                let kind = pick_kind(c.rng, &table);
                let rider = matches!(kind, DetClass::Bicycle | DetClass::Motorcycle);
                let m = c.model(kind, default_category(kind), rider, Posture::Standing);
                let l = m.size[0];
                let centre = s + 0.5 * l;
                let clear_of_ego = !is_ego_lane || (centre.abs() > EGO_CLEAR_M + 0.5 * l);
                if clear_of_ego {
                    // Wander within the lane only as far as the vehicle's width leaves room.
                    let room = (0.5 * (road.lane_w - m.size[1])).clamp(0.0, 0.15);
                    let d = d_lane + c.rng.range(-room, room);
                    let attr = cycle_attr(kind, false);
                    c.moving(m, centre, d, dir, profile, attr);
                }
                let headway = (profile.v0 * c.rng.range(0.8, 2.0)).max(3.0);
                let empty = if c.rng.bernoulli(0.35) { c.rng.range(10.0, 50.0) } else { 0.0 };
                s += l + headway + empty;
            }
        }
    }

    // Parking lanes.
    let fill = if heavy { 0.88 } else { 0.5 };
    for side in 0..2 {
        let sg = side_sign(side);
        let d_park = road.parking_d(side);
        let base_yaw = if side == 0 { 0.0 } else { PI };
        let mut s = s_range.0 + c.rng.range(0.0, 5.0);
        while s < s_range.1 {
            let in_works = works.is_some_and(|(ws, a, b)| ws == side && s + 13.0 > a && s < b);
            if cross_block(s, s + 13.0) || in_works {
                s += 2.0;
                continue;
            }
            if c.rng.bernoulli(fill) {
                let kind = pick_kind(
                    c.rng,
                    &[
                        (DetClass::Car, 0.82),
                        (DetClass::Truck, 0.08),
                        (DetClass::Trailer, 0.03),
                        (DetClass::Bus, 0.02),
                        (DetClass::Motorcycle, 0.05),
                    ],
                );
                let m = c.model(kind, default_category(kind), false, Posture::Standing);
                let l = m.size[0];
                let yaw = base_yaw + if c.rng.bernoulli(0.1) { PI } else { 0.0 };
                // Stay inside the parking lane: the wide vehicles keep to the curb side.
                let slack = (0.5 * (road.parking_w - m.size[1])).max(0.0);
                let d = d_park + sg * c.rng.range(-0.3 * slack, slack);
                c.fixed(m, s + 0.5 * l, d, yaw, cycle_attr(kind, true));
                s += l + if heavy { c.rng.range(0.5, 1.5) } else { c.rng.range(0.8, 3.0) };
            } else {
                let gap = c.rng.range(3.0, 12.0);
                if c.rng.bernoulli(0.12) {
                    // A few loose cones or a barrier in the empty bay.
                    if c.rng.bernoulli(0.6) {
                        for i in 0..1 + c.rng.below(3) {
                            let m =
                                c.model(DetClass::TrafficCone, default_category(DetClass::TrafficCone), false, Posture::Standing);
                            let dd = d_park + c.rng.range(-0.4, 0.4);
                            c.fixed(m, s + 1.0 + 1.2 * i as f64, dd, 0.0, AttrRule::None);
                        }
                    } else {
                        let m = c.model(DetClass::Barrier, default_category(DetClass::Barrier), false, Posture::Standing);
                        c.fixed(m, s + 2.0, d_park, FRAC_PI_2, AttrRule::None);
                    }
                }
                s += gap;
            }
        }
    }

    if let Some((side, a, b)) = works {
        road_works(&mut c, side, a, b);
    }

    // Parking lots (the first one on a side may be a construction site).
    for (side, spot) in spots.iter().enumerate() {
        for (i, &(a, b, d)) in spot.lots.iter().enumerate() {
            if i == 0 && c.rng.bernoulli(0.5) {
                construction_site(&mut c, side, a, b, d);
                continue;
            }
            let mut s = a + 1.4;
            while s + 1.4 < b {
                if c.rng.bernoulli(if heavy { 0.85 } else { 0.6 }) {
                    let m = c.model(DetClass::Car, "vehicle.car", false, Posture::Standing);
                    let yaw = if c.rng.bernoulli(0.5) { FRAC_PI_2 } else { -FRAC_PI_2 };
                    c.fixed(m, s, d, yaw, AttrRule::Parked);
                }
                s += c.rng.range(2.6, 3.0);
            }
        }
        // Parked cycles in the furniture strip.
        let d_strip = side_sign(side) * (road.half_width() + 0.55);
        for &(a, b) in &spot.free_furniture {
            if !c.rng.bernoulli(if heavy { 0.45 } else { 0.25 }) {
                continue;
            }
            let mut s = a;
            while s < b {
                let kind = if c.rng.bernoulli(0.7) { DetClass::Bicycle } else { DetClass::Motorcycle };
                let m = c.model(kind, default_category(kind), false, Posture::Standing);
                let l = m.size[0];
                if s + l > b {
                    break;
                }
                let yaw = if c.rng.bernoulli(0.5) { 0.0 } else { PI };
                c.fixed(m, s + 0.5 * l, d_strip, yaw, AttrRule::Cycle);
                s += l + c.rng.range(0.3, 1.5);
            }
        }
        pedestrians(&mut c, side, s_range, heavy);
    }
    c.out
}

/// Vehicle kinds in traffic lanes (bicycles only in slow lanes).
fn lane_kinds(slow: bool) -> Vec<(DetClass, f64)> {
    let mut k = vec![(DetClass::Car, 0.76), (DetClass::Truck, 0.1), (DetClass::Bus, 0.05), (DetClass::Motorcycle, 0.05)];
    if slow {
        k.push((DetClass::Bicycle, 0.06));
    }
    k
}

/// Barriers along the driving-lane edge of a parking-lane stretch, a cone taper at both ends and a
/// few workers behind the barriers.
fn road_works(c: &mut Ctx, side: usize, a: f64, b: f64) {
    let sg = side_sign(side);
    let edge = c.road.lanes_per_dir as f64 * c.road.lane_w;
    let d_bar = sg * (edge + 0.3);
    let mut s = a + 1.3;
    while s + 1.3 < b {
        let m = c.model(DetClass::Barrier, "movable_object.barrier", false, Posture::Standing);
        let w = m.size[1];
        c.fixed(m, s, d_bar, FRAC_PI_2, AttrRule::None);
        s += w + c.rng.range(0.1, 0.4);
    }
    for (s_end, dir) in [(a, -1.0), (b, 1.0)] {
        for i in 0..3 {
            let m = c.model(DetClass::TrafficCone, "movable_object.trafficcone", false, Posture::Standing);
            let f = i as f64 / 2.0;
            c.fixed(
                m,
                s_end + dir * (0.6 + 1.5 * i as f64),
                sg * (edge + 0.3 + f * (c.road.parking_w - 0.8)),
                0.0,
                AttrRule::None,
            );
        }
    }
    let d_work = c.road.parking_d(side) + sg * 0.4;
    let mut s = a + 2.0;
    for _ in 0..1 + c.rng.below(3) {
        s += c.rng.range(1.0, 6.0);
        if s > b - 1.0 {
            break;
        }
        let m = c.model(DetClass::Pedestrian, "human.pedestrian.construction_worker", false, Posture::Standing);
        let yaw = c.rng.range(-PI, PI);
        c.fixed(m, s, d_work, yaw, AttrRule::Pedestrian);
    }
}

/// A construction vehicle (and possibly a truck) in a lot, fenced by barriers and cones.
fn construction_site(c: &mut Ctx, side: usize, a: f64, b: f64, d_lot: f64) {
    let sg = side_sign(side);
    let m = c.model(DetClass::ConstructionVehicle, "vehicle.construction", false, Posture::Standing);
    let (l, w) = (m.size[0], m.size[1]);
    if b - a < l + 1.0 {
        return;
    }
    let d = d_lot + sg * (0.5 * w - 1.0).max(0.0);
    let s = a + 0.5 + 0.5 * l;
    let yaw = if c.rng.bernoulli(0.5) { 0.0 } else { PI };
    c.fixed(m, s, d, yaw, AttrRule::Parked);
    let x = s + 0.5 * l + 1.0;
    if b - x > 8.0 && c.rng.bernoulli(0.5) {
        let t = c.model(DetClass::Truck, "vehicle.truck", false, Posture::Standing);
        let tl = t.size[0];
        if x + tl < b {
            c.fixed(t, x + 0.5 * tl, d_lot, 0.0, AttrRule::Parked);
        }
    }
    // Cones along the lot front.
    let front = d_lot - sg * 2.0;
    let mut s = a + 0.5;
    while s < b - 0.5 {
        let m = c.model(DetClass::TrafficCone, "movable_object.trafficcone", false, Posture::Standing);
        c.fixed(m, s, front, 0.0, AttrRule::None);
        s += c.rng.range(2.0, 4.0);
    }
}

/// Walkers in one or two sub-lanes, standing and sitting people along the facade line.
fn pedestrians(c: &mut Ctx, side: usize, s_range: (f64, f64), heavy: bool) {
    let sg = side_sign(side);
    let curb = c.road.half_width();
    let outer = curb + c.road.sidewalk_w[side];
    // Sub-lane centres keep walkers (half extent <= 0.42 m) clear of the furniture strip (up to
    // curb + 0.95 m) and of the people standing at the facade line (reaching outer - 1.02 m).
    let (a, b) = (curb + 1.4, outer - 1.45);
    let lanes: Vec<f64> = if b - a >= 0.85 { vec![a, b] } else { vec![(0.5 * (a + b)).max(a)] };
    for d in lanes {
        let dir = if c.rng.bernoulli(0.5) { 1.0 } else { -1.0 };
        let speed = c.rng.range(0.9, 1.6);
        let profile = SpeedProfile::constant(speed);
        let reach = speed * 10.0;
        let mut s = s_range.0 - reach + c.rng.range(0.0, 10.0);
        while s < s_range.1 + reach {
            let group = if heavy && c.rng.bernoulli(0.6) { 2 + c.rng.below(3) } else { 1 };
            for _ in 0..group {
                let cat = pedestrian_category(c.rng);
                let m = c.model(DetClass::Pedestrian, cat, false, Posture::Walking);
                c.moving(m, s, sg * d, dir, profile, AttrRule::Pedestrian);
                s += c.rng.range(1.0, 1.5);
            }
            s += if heavy { c.rng.range(4.0, 14.0) } else { c.rng.range(6.0, 30.0) };
        }
    }
    // Standing and sitting people at the back of the sidewalk, facing the street.
    let d_face = sg * (outer - 0.52);
    let face_yaw = if side == 0 { FRAC_PI_2 } else { -FRAC_PI_2 };
    let mut s = s_range.0 + c.rng.range(0.0, 20.0);
    while s < s_range.1 {
        let group = if heavy && c.rng.bernoulli(0.5) { 3 + c.rng.below(4) } else { 1 + c.rng.below(2) };
        if c.road.cross.is_some_and(|(cs, hw)| s + 0.9 * group as f64 > cs - hw - 1.0 && s < cs + hw + 1.0) {
            s += 5.0;
            continue;
        }
        for _ in 0..group {
            let sitting = c.rng.bernoulli(0.15);
            let posture = if sitting { Posture::Sitting } else { Posture::Standing };
            let cat = if sitting { "human.pedestrian.adult" } else { pedestrian_category(c.rng) };
            let m = c.model(DetClass::Pedestrian, cat, false, posture);
            // A sitting person's length (legs) points to the street; back against the facade.
            let d = if sitting { sg * (outer - 0.5) } else { d_face };
            let yaw = face_yaw + if sitting { 0.0 } else { c.rng.range(-0.25, 0.25) };
            c.fixed(m, s, d, yaw, AttrRule::Pedestrian);
            s += 0.9;
        }
        s += if heavy { c.rng.range(6.0, 18.0) } else { c.rng.range(10.0, 40.0) };
    }
}
