//! Colours: a categorical palette (instance ids, classes, curves), the viridis and turbo colour maps,
//! and the fixed colours of the figures (ground truth green, predictions red, Q parts).

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

pub const WHITE: Rgb = Rgb(255, 255, 255);
pub const BLACK: Rgb = Rgb(0, 0, 0);
pub const TEXT: Rgb = Rgb(30, 30, 30);
pub const GRID: Rgb = Rgb(225, 225, 225);
/// BEV background (dark, so points and boxes stand out as in the paper's figures).
pub const BEV_BG: Rgb = Rgb(18, 18, 24);
pub const BEV_POINT: Rgb = Rgb(170, 170, 180);
/// Ground-truth boxes (the paper's Fig. 4: green).
pub const GT: Rgb = Rgb(40, 220, 90);
/// Predicted boxes (the paper's Fig. 4: red).
pub const PRED: Rgb = Rgb(240, 60, 50);
/// Box centres (the paper's Fig. 1: yellow crosses).
pub const CENTER: Rgb = Rgb(255, 215, 0);
/// Q_vis, Q_mask, Q_unobs.
pub const Q_VIS: Rgb = Rgb(60, 140, 255);
pub const Q_MASK: Rgb = Rgb(255, 150, 30);
pub const Q_UNOBS: Rgb = Rgb(240, 60, 220);
/// Visible-only centroid and hallucinated centroid markers.
pub const VIS_CENTROID: Rgb = Rgb(0, 220, 255);
pub const HAL_CENTROID: Rgb = Rgb(255, 80, 200);

/// Tableau-style categorical palette (distinguishable on white and dark backgrounds).
pub const CATEGORICAL: [Rgb; 20] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(214, 39, 40),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
    Rgb(188, 189, 34),
    Rgb(23, 190, 207),
    Rgb(174, 199, 232),
    Rgb(255, 187, 120),
    Rgb(152, 223, 138),
    Rgb(255, 152, 150),
    Rgb(197, 176, 213),
    Rgb(196, 156, 148),
    Rgb(247, 182, 210),
    Rgb(219, 219, 141),
    Rgb(158, 218, 229),
    Rgb(57, 59, 121),
];

/// Colour of category `i` (cycles through [`CATEGORICAL`]).
pub fn categorical(i: usize) -> Rgb {
    CATEGORICAL[i % CATEGORICAL.len()]
}

/// A bright colour for instance id `id`: golden-ratio hue steps so neighbouring ids differ.
pub fn instance(id: usize) -> Rgb {
    let h = (id as f32 * 0.618_034 + 0.11).fract();
    let s = if id % 2 == 0 { 0.85 } else { 0.65 };
    hsv(h, s, 1.0)
}

/// HSV (all in 0..1) to RGB.
pub fn hsv(h: f32, s: f32, v: f32) -> Rgb {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let i = h6.floor() as i32;
    let f = h6 - i as f32;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = match i.rem_euclid(6) {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    rgb_f(r, g, b)
}

/// From floats in 0..1.
pub fn rgb_f(r: f32, g: f32, b: f32) -> Rgb {
    let c = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    Rgb(c(r), c(g), c(b))
}

fn lerp_table(t: f32, table: &[[f32; 3]]) -> Rgb {
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let x = t * (table.len() - 1) as f32;
    let i = (x.floor() as usize).min(table.len() - 2);
    let f = x - i as f32;
    let (a, b) = (table[i], table[i + 1]);
    rgb_f(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))
}

/// Viridis at `t` in 0..1 (9 control points of matplotlib's map, linearly interpolated).
pub fn viridis(t: f32) -> Rgb {
    const V: [[f32; 3]; 9] = [
        [0.267, 0.005, 0.329],
        [0.283, 0.141, 0.458],
        [0.254, 0.265, 0.530],
        [0.207, 0.372, 0.553],
        [0.164, 0.471, 0.558],
        [0.128, 0.567, 0.551],
        [0.135, 0.659, 0.518],
        [0.478, 0.821, 0.318],
        [0.993, 0.906, 0.144],
    ];
    lerp_table(t, &V)
}

/// Turbo at `t` in 0..1 (Google's polynomial approximation).
pub fn turbo(t: f32) -> Rgb {
    let x = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let r = 0.135_721_38 + x * (4.615_392_6 + x * (-42.660_32 + x * (132.131_08 + x * (-152.942_4 + x * 59.286_38))));
    let g = 0.091_402_61 + x * (2.194_188_4 + x * (4.842_966_6 + x * (-14.185_033 + x * (4.277_298_6 + x * 2.829_566))));
    let b = 0.106_673_3 + x * (12.641_946 + x * (-60.582_05 + x * (110.362_77 + x * (-89.903_11 + x * 27.348_25))));
    rgb_f(r, g, b)
}

/// Mix two colours: `t` = 0 gives `a`, 1 gives `b`.
pub fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    let t = t.clamp(0.0, 1.0);
    let m = |x: u8, y: u8| (x as f32 + t * (y as f32 - x as f32)).round() as u8;
    Rgb(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_cover_their_ends_and_instances_differ() {
        assert_eq!(viridis(0.0), rgb_f(0.267, 0.005, 0.329));
        assert_eq!(viridis(1.0), rgb_f(0.993, 0.906, 0.144));
        assert_eq!(viridis(f32::NAN), viridis(0.0));
        let t = turbo(0.5);
        assert!(t.1 > 150, "{t:?}");
        assert_ne!(instance(0), instance(1));
        assert_eq!(hsv(0.0, 1.0, 1.0), Rgb(255, 0, 0));
    }
}
