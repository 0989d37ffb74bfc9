//! The street of a scene in road coordinates: `s` metres along a gently curving centre line (which runs
//! along global +x), `d` metres to the left of it. Right-hand traffic: lanes with `d < 0` drive towards
//! +s, lanes with `d > 0` towards -s. Across the street, from the centre out: driving lanes, a parking
//! lane, the curb, the sidewalk (raised by the curb height), then terrain where buildings stand. An
//! optional cross street cuts through the sidewalks and the building rows at road level.
use crate::data::classes::category_index;

/// Where a ground point lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Region {
    /// Driving and parking lanes and the cross street (drivable).
    Road,
    /// The raised sidewalks.
    Sidewalk,
    /// Everything beyond the sidewalks (lawns, building lots), raised like the sidewalk.
    Terrain,
}

impl Region {
    /// The lidarseg category of the ground there.
    pub fn category(self) -> u8 {
        let name = match self {
            Region::Road => "flat.driveable_surface",
            Region::Sidewalk => "flat.sidewalk",
            Region::Terrain => "flat.terrain",
        };
        category_index(name).unwrap_or(0)
    }
}

/// Street geometry of one scene (global frame, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    /// Global xy of the centre line at `s = 0`.
    pub origin: [f64; 2],
    /// Lateral amplitude (m) and wavelength (m) and phase (rad) of the centre-line curve.
    pub curve_amp: f64,
    pub curve_len: f64,
    pub curve_phase: f64,
    /// Driving lanes per direction.
    pub lanes_per_dir: usize,
    /// Width of a driving lane, m.
    pub lane_w: f64,
    /// Width of the parking lane on each side, m.
    pub parking_w: f64,
    /// Sidewalk width on the right (`d < 0`) and left (`d > 0`) side, m.
    pub sidewalk_w: [f64; 2],
    /// Curb height: sidewalks and terrain sit this much above the road surface, m.
    pub curb_h: f64,
    /// Cross street: centre `s` and half width, m.
    pub cross: Option<(f64, f64)>,
}

impl Road {
    /// Half width of the paved street between the curbs (lanes + parking lane), m.
    pub fn half_width(&self) -> f64 {
        self.lanes_per_dir as f64 * self.lane_w + self.parking_w
    }

    /// `d` of the outer edge of the sidewalk on side `side` (0 right, 1 left), signed.
    pub fn sidewalk_outer(&self, side: usize) -> f64 {
        side_sign(side) * (self.half_width() + self.sidewalk_w[side])
    }

    fn curve_k(&self) -> f64 {
        std::f64::consts::TAU / self.curve_len
    }

    /// Global xy of the centre line at `s`.
    pub fn center(&self, s: f64) -> [f64; 2] {
        let k = self.curve_k();
        let y = self.curve_amp * ((k * s + self.curve_phase).sin() - self.curve_phase.sin());
        [self.origin[0] + s, self.origin[1] + y]
    }

    /// Heading of the centre line at `s` (radians from global +x).
    pub fn heading(&self, s: f64) -> f64 {
        let k = self.curve_k();
        (self.curve_amp * k * (k * s + self.curve_phase).cos()).atan()
    }

    /// Centre-line point and (sin, cos) of the heading at `s`, from one `sin_cos` (hot path of the
    /// ground march).
    #[inline]
    fn frame_at(&self, s: f64) -> ([f64; 2], f64, f64) {
        let k = self.curve_k();
        let (sa, ca) = (k * s + self.curve_phase).sin_cos();
        let y = self.curve_amp * (sa - self.curve_phase.sin());
        let slope = self.curve_amp * k * ca;
        let cs = 1.0 / (1.0 + slope * slope).sqrt();
        ([self.origin[0] + s, self.origin[1] + y], slope * cs, cs)
    }

    /// Global xy of road coordinates `(s, d)`.
    pub fn point(&self, s: f64, d: f64) -> [f64; 2] {
        let (c, sn, cs) = self.frame_at(s);
        [c[0] - d * sn, c[1] + d * cs]
    }

    /// Road coordinates `(s, d)` of a global xy (a few fixed-point steps; exact to well below a
    /// millimetre for the gentle curves used here).
    pub fn to_road(&self, x: f64, y: f64) -> (f64, f64) {
        let mut s = x - self.origin[0];
        if self.curve_amp == 0.0 {
            return (s, y - self.origin[1]);
        }
        let mut d = 0.0;
        for _ in 0..3 {
            let (c, sn, cs) = self.frame_at(s);
            let (dx, dy) = (x - c[0], y - c[1]);
            d = -dx * sn + dy * cs;
            s += (dx * cs + dy * sn) * cs;
        }
        (s, d)
    }

    /// Whether `(s, d)` lies on the cross street beyond the main street's curbs.
    fn on_cross(&self, s: f64) -> bool {
        self.cross.is_some_and(|(sc, hw)| (s - sc).abs() < hw)
    }

    /// Region at road coordinates.
    pub fn region_sd(&self, s: f64, d: f64) -> Region {
        let a = d.abs();
        let hw = self.half_width();
        if a < hw || self.on_cross(s) {
            Region::Road
        } else if a < hw + self.sidewalk_w[side_of(d)] {
            Region::Sidewalk
        } else {
            Region::Terrain
        }
    }

    /// Region at a global xy.
    pub fn region(&self, x: f64, y: f64) -> Region {
        let (s, d) = self.to_road(x, y);
        self.region_sd(s, d)
    }

    /// Whether the ground at `(s, d)` is raised by the curb height.
    pub fn raised_sd(&self, s: f64, d: f64) -> bool {
        self.region_sd(s, d) != Region::Road
    }

    /// Centre `d` of driving lane `k` (0 = next to the centre line) of direction `dir` (+1 drives
    /// towards +s on the right half, -1 towards -s on the left half).
    pub fn lane_d(&self, dir: f64, k: usize) -> f64 {
        -dir.signum() * (k as f64 + 0.5) * self.lane_w
    }

    /// Centre `d` of the parking lane on side `side`.
    pub fn parking_d(&self, side: usize) -> f64 {
        side_sign(side) * (self.lanes_per_dir as f64 * self.lane_w + 0.5 * self.parking_w)
    }

    /// Painted lane markings (0.15 m lines): the dashed lane separators, the double centre line and
    /// the solid lines between driving and parking lanes.
    pub fn is_marking(&self, s: f64, d: f64) -> bool {
        if self.on_cross(s) && d.abs() >= self.half_width() - self.parking_w {
            return false;
        }
        let a = d.abs();
        let half_line = 0.075;
        // Double solid centre line at |d| = 0.1.
        if (a - 0.1).abs() < half_line {
            return true;
        }
        // Dashed separators between lanes of one direction: 3 m paint, 6 m gap.
        for k in 1..self.lanes_per_dir {
            if (a - k as f64 * self.lane_w).abs() < half_line && s.rem_euclid(9.0) < 3.0 {
                return true;
            }
        }
        // Solid edge line at the parking lane.
        (a - self.lanes_per_dir as f64 * self.lane_w).abs() < half_line
    }
}

/// +1 for the left side (`d > 0`), -1 for the right.
pub fn side_sign(side: usize) -> f64 {
    if side == 0 {
        -1.0
    } else {
        1.0
    }
}

/// Side index of a lateral offset: 0 right (`d < 0`), 1 left.
pub fn side_of(d: f64) -> usize {
    usize::from(d >= 0.0)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn test_road() -> Road {
        Road {
            origin: [2000.0, 0.0],
            curve_amp: 4.0,
            curve_len: 400.0,
            curve_phase: 0.7,
            lanes_per_dir: 2,
            lane_w: 3.5,
            parking_w: 2.4,
            sidewalk_w: [3.0, 4.0],
            curb_h: 0.15,
            cross: Some((30.0, 5.0)),
        }
    }

    #[test]
    fn road_coordinates_roundtrip_and_regions() {
        let r = test_road();
        for &(s, d) in &[(0.0, 0.0), (-80.0, 12.0), (55.5, -20.0), (140.0, 3.3)] {
            let p = r.point(s, d);
            let (s2, d2) = r.to_road(p[0], p[1]);
            assert!((s - s2).abs() < 1e-4 && (d - d2).abs() < 1e-4, "({s},{d}) -> ({s2},{d2})");
        }
        assert_eq!(r.region_sd(0.0, 9.0), Region::Road);
        assert_eq!(r.region_sd(0.0, -10.0), Region::Sidewalk);
        assert_eq!(r.region_sd(0.0, 13.0), Region::Sidewalk);
        assert_eq!(r.region_sd(0.0, 14.5), Region::Terrain);
        assert_eq!(r.region_sd(30.0, 30.0), Region::Road); // cross street
        assert!(r.is_marking(1.0, 3.5) && !r.is_marking(5.0, 3.5) && r.is_marking(5.0, 7.0));
        assert_eq!(r.lane_d(1.0, 0), -1.75);
        assert_eq!(r.lane_d(-1.0, 1), 5.25);
    }
}
