//! The ground: a smooth analytic height field (a sum of low-frequency plane waves, within ±0.2 m) plus
//! the curb step of the street, and the ray–ground intersection (a Lipschitz-bounded march followed by
//! bisection, which also finds the vertical curb faces as the discontinuity of the height).
use crate::data::synth::road::{Region, Road};
use crate::geom::transform::Vec3;
use crate::util::rng::Rng;

/// Smallest march step, m (features of the ground are metres wide, the curb is a step).
const MIN_STEP: f64 = 0.2;
/// Bisection iterations (the bracket shrinks to MIN_STEP / 2^24).
const BISECT: usize = 24;

/// One plane wave `amp · sin(kx x + ky y + phase)` (global metres).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Wave {
    amp: f64,
    kx: f64,
    ky: f64,
    phase: f64,
}

/// The ground of one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Ground {
    waves: Vec<Wave>,
    /// Upper bound of |∇h| of the smooth part (dimensionless slope).
    slope_bound: f64,
    /// Bound of |h| of the smooth part, m.
    amp_bound: f64,
    pub road: Road,
}

/// A ray–ground hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundHit {
    pub t: f64,
    pub normal: Vec3,
    pub region: Region,
    /// Painted lane marking (higher reflectivity).
    pub marking: bool,
}

impl Ground {
    /// Random gentle ground for a street: four waves with wavelengths 25–120 m whose amplitudes sum
    /// to at most 0.2 m.
    pub fn random(rng: &mut Rng, road: Road) -> Ground {
        let n = 4;
        let mut waves = Vec::with_capacity(n);
        let total = rng.range(0.08, 0.2);
        let weights: Vec<f64> = (0..n).map(|_| rng.range(0.3, 1.0)).collect();
        let wsum: f64 = weights.iter().sum();
        for w in weights {
            let wavelength = rng.range(25.0, 120.0);
            let dir = rng.range(0.0, std::f64::consts::TAU);
            let k = std::f64::consts::TAU / wavelength;
            waves.push(Wave { amp: total * w / wsum, kx: k * dir.cos(), ky: k * dir.sin(), phase: rng.range(0.0, 6.3) });
        }
        Ground::from_waves(waves, road)
    }

    /// A perfectly flat ground (unit tests).
    pub fn flat(road: Road) -> Ground {
        Ground::from_waves(Vec::new(), road)
    }

    fn from_waves(waves: Vec<Wave>, road: Road) -> Ground {
        let slope_bound = waves.iter().map(|w| w.amp.abs() * w.kx.hypot(w.ky)).sum();
        let amp_bound = waves.iter().map(|w| w.amp.abs()).sum();
        Ground { waves, slope_bound, amp_bound, road }
    }

    /// The same height field under another street layout.
    pub fn with_road(self, road: Road) -> Ground {
        Ground { road, ..self }
    }

    /// Smooth height (without the curb), m.
    pub fn base_height(&self, x: f64, y: f64) -> f64 {
        self.waves.iter().map(|w| w.amp * (w.kx * x + w.ky * y + w.phase).sin()).sum()
    }

    /// Gradient of the smooth height.
    pub fn gradient(&self, x: f64, y: f64) -> [f64; 2] {
        self.waves.iter().fold([0.0, 0.0], |g, w| {
            let c = w.amp * (w.kx * x + w.ky * y + w.phase).cos();
            [g[0] + c * w.kx, g[1] + c * w.ky]
        })
    }

    /// Ground height including the curb step, m.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let (s, d) = self.road.to_road(x, y);
        self.base_height(x, y) + if self.road.raised_sd(s, d) { self.road.curb_h } else { 0.0 }
    }

    /// Nearest hit of the ray `o + t d` (`d` unit) with `t ∈ (t_min, t_max]`.
    pub fn intersect(&self, o: Vec3, d: Vec3, t_min: f64, t_max: f64) -> Option<GroundHit> {
        let h_lo = -self.amp_bound;
        let h_hi = self.amp_bound + self.road.curb_h;
        let (mut t_lo, mut t_hi) = (t_min.max(0.0), t_max);
        if d[2] < 0.0 {
            t_lo = t_lo.max((o[2] - h_hi) / -d[2]);
            t_hi = t_hi.min((o[2] - h_lo) / -d[2]);
        } else if d[2] > 0.0 {
            t_hi = t_hi.min((h_hi - o[2]) / d[2]);
        } else if o[2] > h_hi {
            return None;
        }
        if !(t_lo <= t_hi) {
            return None;
        }
        let at = |t: f64| [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
        let f = |t: f64| {
            let p = at(t);
            p[2] - self.height(p[0], p[1])
        };
        let mut t = t_lo;
        if f(t) <= 0.0 {
            // The ray starts below the ground (not a LiDAR situation): report the entry point.
            return Some(self.hit_at(t, at(t), d, false));
        }
        let rate = d[2].abs() + self.slope_bound * d[0].hypot(d[1]);
        for _ in 0..100_000 {
            let p = at(t);
            // Clearance above the highest surface that can be here (smooth part + curb): the ray cannot
            // meet the ground before it has closed that gap at `rate` metres per metre.
            let clearance = p[2] - (self.base_height(p[0], p[1]) + self.road.curb_h);
            let step = if clearance > 0.0 && rate > 0.0 { (clearance / rate).max(MIN_STEP) } else { MIN_STEP };
            let t_next = (t + step).min(t_hi);
            if f(t_next) <= 0.0 {
                let (mut a, mut b) = (t, t_next);
                for _ in 0..BISECT {
                    let m = 0.5 * (a + b);
                    if f(m) > 0.0 {
                        a = m;
                    } else {
                        b = m;
                    }
                }
                // A bracket that straddles the curb line ends on the curb's vertical face.
                let (pa, pb) = (at(a), at(b));
                let (sa, da) = self.road.to_road(pa[0], pa[1]);
                let (sb, db) = self.road.to_road(pb[0], pb[1]);
                let curb_face = self.road.raised_sd(sa, da) != self.road.raised_sd(sb, db);
                return Some(self.hit_at(b, pb, d, curb_face));
            }
            if t_next >= t_hi {
                return None;
            }
            t = t_next;
        }
        None
    }

    fn hit_at(&self, t: f64, p: Vec3, d: Vec3, curb_face: bool) -> GroundHit {
        let (s, dd) = self.road.to_road(p[0], p[1]);
        let region = self.road.region_sd(s, dd);
        let normal = if curb_face {
            let h = d[0].hypot(d[1]).max(1e-12);
            [-d[0] / h, -d[1] / h, 0.0]
        } else {
            let g = self.gradient(p[0], p[1]);
            let n = (1.0 + g[0] * g[0] + g[1] * g[1]).sqrt();
            [-g[0] / n, -g[1] / n, 1.0 / n]
        };
        let marking = region == Region::Road && !curb_face && self.road.is_marking(s, dd);
        GroundHit { t, normal, region, marking }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::primitives::normalize;
    use crate::data::synth::road::tests::test_road;

    #[test]
    fn flat_ground_hit_is_exact() {
        let g = Ground::flat(test_road());
        let o = [2000.0, -1.75, 1.84];
        let d = normalize([1.0, 0.0, -0.1]);
        let h = g.intersect(o, d, 0.0, 70.0).expect("hit");
        let expect = 1.84 / 0.1 * (1.0f64 + 0.01).sqrt();
        assert!((h.t - expect).abs() < 1e-5, "{} vs {expect}", h.t);
        assert_eq!(h.region, Region::Road);
        assert!((h.normal[2] - 1.0).abs() < 1e-12);
        // Level and upward rays from above the ground never hit; a too short range misses.
        assert!(g.intersect(o, [1.0, 0.0, 0.0], 0.0, 70.0).is_none());
        assert!(g.intersect(o, normalize([1.0, 0.0, 0.2]), 0.0, 70.0).is_none());
        assert!(g.intersect(o, d, 0.0, 10.0).is_none());
    }

    #[test]
    fn uneven_ground_hit_lies_on_the_surface_and_curb_faces_are_found() {
        let g = Ground::random(&mut Rng::new(9), test_road());
        assert!(g.amp_bound <= 0.2 + 1e-12);
        let o = [2000.0, -1.75, 1.84 + g.height(2000.0, -1.75)];
        let mut rng = Rng::new(1);
        for _ in 0..500 {
            let d = normalize([rng.normal(), rng.normal(), -rng.range(0.02, 1.0)]);
            if let Some(h) = g.intersect(o, d, 0.0, 70.0) {
                let p = [o[0] + h.t * d[0], o[1] + h.t * d[1], o[2] + h.t * d[2]];
                let (s, dd) = g.road.to_road(p[0], p[1]);
                // A hit on a curb face (main or cross street) sits where the raised state flips.
                let raised = |e: f64| {
                    let (s, d) = g.road.to_road(p[0] + e * d[0], p[1] + e * d[1]);
                    g.road.raised_sd(s, d)
                };
                let on_curb = raised(-0.01) != raised(0.01);
                let err = p[2] - g.height(p[0], p[1]);
                assert!(err.abs() < 1e-4 || on_curb, "off the surface by {err} at s={s} d={dd}");
            }
        }
        // A low ray across the street towards the right sidewalk hits the curb face 9.4 m to the side.
        let g = Ground::flat(test_road());
        let o = [2000.0, 0.0, g.height(2000.0, 0.0) + 0.07];
        let d = normalize([0.0, -1.0, -0.001]);
        let h = g.intersect(o, d, 0.0, 70.0).expect("curb");
        let p = [o[0] + h.t * d[0], o[1] + h.t * d[1]];
        let (_, dd) = g.road.to_road(p[0], p[1]);
        assert!((dd + g.road.half_width()).abs() < 0.01, "hit at d = {dd}");
        assert_eq!(h.region, Region::Sidewalk);
        assert!(h.normal[2].abs() < 1e-9 && h.normal[1] > 0.9);
    }
}
