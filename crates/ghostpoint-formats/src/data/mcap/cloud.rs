//! Packed point records → ghostpoint points, shared by `sensor_msgs/PointCloud2` and `foxglove.PointCloud`.
//!
//! A cloud is `height` rows of `width` points; point `(r, c)` starts at byte `r·row_step + c·point_step`
//! (so rows may be padded), and each named field sits at its byte offset inside the point with a numeric
//! type. Fields are matched by name: `x`, `y`, `z`; intensity from `intensity`, `i` or `reflectivity`;
//! `ring`; per-point time from `t`, `time` or `timestamp` (case-insensitive). A missing intensity reads
//! as 0. Points whose x, y or z is not finite are skipped and counted (the `is_dense = false` case).
//! Intensity is divided by 255 (the `[x, y, z, intensity/255, Δt]` convention). Δt is 0, except for
//! clouds ghostpoint wrote itself, whose `dt` field (seconds before the keyframe) is read back into it.
use crate::data::scan::Point;

/// Numeric field types (named after their meaning, numbered per format by the callers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NumKind {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    F32,
    F64,
}

impl NumKind {
    pub fn size(self) -> usize {
        match self {
            NumKind::U8 | NumKind::I8 => 1,
            NumKind::U16 | NumKind::I16 => 2,
            NumKind::U32 | NumKind::I32 | NumKind::F32 => 4,
            NumKind::F64 => 8,
        }
    }
    /// ROS `sensor_msgs/PointField` numbering: INT8 1, UINT8 2, INT16 3, UINT16 4, INT32 5, UINT32 6,
    /// FLOAT32 7, FLOAT64 8.
    pub fn from_ros(v: u8) -> Option<NumKind> {
        Some(match v {
            1 => NumKind::I8,
            2 => NumKind::U8,
            3 => NumKind::I16,
            4 => NumKind::U16,
            5 => NumKind::I32,
            6 => NumKind::U32,
            7 => NumKind::F32,
            8 => NumKind::F64,
            _ => return None,
        })
    }
    /// foxglove `PackedElementField.NumericType`: UINT8 1, INT8 2, UINT16 3, INT16 4, UINT32 5, INT32 6,
    /// FLOAT32 7, FLOAT64 8.
    pub fn from_foxglove(v: i32) -> Option<NumKind> {
        Some(match v {
            1 => NumKind::U8,
            2 => NumKind::I8,
            3 => NumKind::U16,
            4 => NumKind::I16,
            5 => NumKind::U32,
            6 => NumKind::I32,
            7 => NumKind::F32,
            8 => NumKind::F64,
            _ => return None,
        })
    }
    pub fn to_foxglove(self) -> i32 {
        match self {
            NumKind::U8 => 1,
            NumKind::I8 => 2,
            NumKind::U16 => 3,
            NumKind::I16 => 4,
            NumKind::U32 => 5,
            NumKind::I32 => 6,
            NumKind::F32 => 7,
            NumKind::F64 => 8,
        }
    }

    #[inline]
    fn read(self, b: &[u8], big: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                (if big { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
            }};
        }
        match self {
            NumKind::U8 => b[0] as f64,
            NumKind::I8 => b[0] as i8 as f64,
            NumKind::U16 => num!(u16, 2),
            NumKind::I16 => num!(i16, 2),
            NumKind::U32 => num!(u32, 4),
            NumKind::I32 => num!(i32, 4),
            NumKind::F32 => num!(f32, 4),
            NumKind::F64 => num!(f64, 8),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub name: String,
    pub offset: u32,
    pub kind: NumKind,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    pub fields: Vec<Field>,
    pub point_step: u32,
    pub width: u32,
    pub height: u32,
    pub row_step: u32,
    /// Byte order of the point data.
    pub big_endian: bool,
}

/// Decoded points of one message.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    pub points: Vec<Point>,
    pub ring: Option<Vec<u8>>,
    /// Per-point time field as stored (units are the sensor driver's), when present.
    pub time: Option<Vec<f64>>,
    /// Points skipped for non-finite coordinates or coordinates beyond ±4096 m.
    pub skipped_non_finite: usize,
    pub frame_id: String,
    /// Header / message timestamp, nanoseconds.
    pub stamp_ns: i64,
}

fn find<'a>(fields: &'a [Field], names: &[&str]) -> Option<&'a Field> {
    names
        .iter()
        .find_map(|n| fields.iter().find(|f| f.name == *n))
        .or_else(|| names.iter().find_map(|n| fields.iter().find(|f| f.name.eq_ignore_ascii_case(n))))
}

/// Decode `data` laid out as `layout`.
pub fn decode(layout: &Layout, data: &[u8]) -> Result<Cloud, String> {
    let step = layout.point_step as usize;
    for f in &layout.fields {
        if f.offset as usize + f.kind.size() > step {
            return Err(format!("field {:?} at offset {} does not fit in point_step {step}", f.name, f.offset));
        }
    }
    let (w, h, row) = (layout.width as usize, layout.height as usize, layout.row_step as usize);
    if w > 0 && h > 0 {
        let row_bytes = w.checked_mul(step).ok_or("width × point_step overflows")?;
        if h > 1 && row < row_bytes {
            return Err(format!("row_step {row} is smaller than width {w} × point_step {step}"));
        }
        let need = (h - 1).checked_mul(row).and_then(|v| v.checked_add(row_bytes)).ok_or("cloud size overflows")?;
        if need > data.len() {
            return Err(format!("{h} rows of {w} points need {need} bytes, data has {}", data.len()));
        }
    }
    let [x, y, z] = ["x", "y", "z"].map(|n| find(&layout.fields, &[n]));
    let (Some(x), Some(y), Some(z)) = (x, y, z) else {
        let names: Vec<&str> = layout.fields.iter().map(|f| f.name.as_str()).collect();
        return Err(format!("no x/y/z fields (fields: {names:?})"));
    };
    let inten = find(&layout.fields, &["intensity", "i", "reflectivity"]);
    let ring = find(&layout.fields, &["ring"]);
    let time = find(&layout.fields, &["t", "time", "timestamp"]);
    let dt = layout.fields.iter().find(|f| f.name == "dt");
    let big = layout.big_endian;
    let mut out = Cloud {
        points: Vec::with_capacity(w * h),
        ring: ring.map(|_| Vec::with_capacity(w * h)),
        time: time.map(|_| Vec::with_capacity(w * h)),
        ..Default::default()
    };
    // Fast path for the common all-float32 little-endian xyz(+intensity) layout.
    let fast = !big && [x, y, z].iter().all(|f| f.kind == NumKind::F32) && inten.is_none_or(|f| f.kind == NumKind::F32);
    let f32_at = |p: &[u8], o: u32| {
        let o = o as usize;
        f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]])
    };
    for r in 0..h {
        for c in 0..w {
            let base = r * row + c * step;
            let p = &data[base..base + step];
            let (px, py, pz, pi) = if fast {
                (f32_at(p, x.offset), f32_at(p, y.offset), f32_at(p, z.offset), inten.map_or(0.0, |f| f32_at(p, f.offset)))
            } else {
                let rd = |f: &Field| f.kind.read(&p[f.offset as usize..], big) as f32;
                (rd(x), rd(y), rd(z), inten.map_or(0.0, rd))
            };
            if !crate::geom::voxel::plausible([px, py, pz]) {
                out.skipped_non_finite += 1;
                continue;
            }
            let pdt = dt.map_or(0.0, |f| f.kind.read(&p[f.offset as usize..], big) as f32);
            out.points.push([px, py, pz, pi / 255.0, pdt]);
            if let (Some(f), Some(v)) = (ring, out.ring.as_mut()) {
                v.push(f.kind.read(&p[f.offset as usize..], big).clamp(0.0, 255.0) as u8);
            }
            if let (Some(f), Some(v)) = (time, out.time.as_mut()) {
                v.push(f.kind.read(&p[f.offset as usize..], big));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixed_types_big_endian_padding_and_nan() {
        // Point: x f64 BE @0, y i16 BE @8, z f32 BE @10, reflectivity u16 BE @14, ring u8 @16; step 18,
        // two rows of two points, row_step 40 (4 bytes of padding per row).
        let mut data = vec![0u8; 80];
        let put = |d: &mut Vec<u8>, base: usize, x: f64, y: i16, z: f32, refl: u16, ring: u8| {
            d[base..base + 8].copy_from_slice(&x.to_be_bytes());
            d[base + 8..base + 10].copy_from_slice(&y.to_be_bytes());
            d[base + 10..base + 14].copy_from_slice(&z.to_be_bytes());
            d[base + 14..base + 16].copy_from_slice(&refl.to_be_bytes());
            d[base + 16] = ring;
        };
        put(&mut data, 0, 1.5, -2, 0.25, 255, 3);
        put(&mut data, 18, f64::NAN, 0, 0.0, 0, 0);
        put(&mut data, 40, -7.0, 300, -1.0, 51, 9);
        put(&mut data, 58, 2.0, 1, 1.0, 0, 1);
        let f = |n: &str, o, k| Field { name: n.into(), offset: o, kind: k };
        let layout = Layout {
            fields: vec![
                f("x", 0, NumKind::F64),
                f("y", 8, NumKind::I16),
                f("z", 10, NumKind::F32),
                f("reflectivity", 14, NumKind::U16),
                f("ring", 16, NumKind::U8),
            ],
            point_step: 18,
            width: 2,
            height: 2,
            row_step: 40,
            big_endian: true,
        };
        let c = decode(&layout, &data).unwrap();
        assert_eq!(c.skipped_non_finite, 1);
        assert_eq!(c.points, vec![[1.5, -2.0, 0.25, 1.0, 0.0], [-7.0, 300.0, -1.0, 0.2, 0.0], [2.0, 1.0, 1.0, 0.0, 0.0]]);
        assert_eq!(c.ring, Some(vec![3, 9, 1]));
        // The last row needs no padding: 40 + 36 bytes suffice.
        assert_eq!(decode(&layout, &data[..76]).unwrap().points.len(), 3);
        assert!(decode(&layout, &data[..75]).unwrap_err().contains("need 76 bytes"));
        let mut bad = layout.clone();
        bad.fields[0].offset = 12;
        assert!(decode(&bad, &data).is_err());
        bad = layout.clone();
        bad.row_step = u32::MAX;
        assert!(decode(&bad, &data).is_err());
    }
}
