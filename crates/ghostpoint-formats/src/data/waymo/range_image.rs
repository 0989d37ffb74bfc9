//! Waymo range images ↔ points in the vehicle frame, reproducing `range_image_utils` and
//! `frame_utils.convert_range_image_to_point_cloud` of the Waymo Open Dataset toolkit.
//!
//! Format facts reproduced here:
//! * A range image is a zlib-compressed serialized `MatrixFloat` of shape `[H, W, 4]`, channels
//!   (range, intensity, elongation, is_in_nlz). The TOP laser's first return also carries
//!   `range_image_pose_compressed`, a `[H, W, 6]` per-pixel vehicle pose (roll, pitch, yaw, x, y, z), used
//!   for both returns.
//! * Row inclinations: the calibration's `beam_inclinations` when present (ascending), otherwise `H` values
//!   uniformly spaced at pixel centres, `min + (i + 0.5) / H · (max − min)`. Either list is then reversed, so
//!   row 0 is the highest beam.
//! * Column azimuths: `az(c) = (2 · (W − c − 0.5) / W − 1) · π − az_correction` with
//!   `az_correction = atan2(E[1][0], E[0][0])` of the 4×4 extrinsic `E` (sensor → vehicle). (The sensor
//!   yaw is subtracted: columns are laid out by vehicle-frame azimuth; the extrinsic adds it back.)
//! * Sensor-frame point: `r · (cos az cos incl, sin az cos incl, sin incl)`, then `E` to the vehicle frame.
//!   With a pixel pose `P = [Rz(yaw) Ry(pitch) Rx(roll) | t]` the vehicle-frame point is taken to the
//!   global frame with `P` and back into the frame's vehicle frame with the inverse of the frame pose.
//! * Pixels with range ≤ 0 are no return and are dropped, as are non-finite ranges and points beyond
//!   ±4096 m (`geom::voxel::MAX_COORD_M`).
//!
//! The arithmetic is done in f64 (Waymo's is f32), so results agree to float32 rounding.
use crate::data::waymo::proto::{self, MatrixFloat, MatrixShape};
use crate::error::{Error, Result};
use prost::Message;
use std::f64::consts::PI;
use std::io::Read;
use std::path::Path;

/// Largest decompressed matrix accepted (the real ones are < 5 MiB); guards against zlib bombs.
pub const MAX_DECOMPRESSED: u64 = 64 << 20;

/// Row-major 4×4.
pub type Mat4 = [[f64; 4]; 4];

/// A dense `[H, W, C]` float tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

impl Matrix {
    pub fn zeros(height: usize, width: usize, channels: usize) -> Matrix {
        Matrix { height, width, channels, data: vec![0.0; height * width * channels] }
    }
    #[inline]
    pub fn at(&self, row: usize, col: usize) -> &[f32] {
        let i = (row * self.width + col) * self.channels;
        &self.data[i..i + self.channels]
    }
    #[inline]
    pub fn at_mut(&mut self, row: usize, col: usize) -> &mut [f32] {
        let i = (row * self.width + col) * self.channels;
        &mut self.data[i..i + self.channels]
    }

    /// Serialize as a `MatrixFloat` and zlib-compress it, as Waymo stores range images.
    pub fn to_compressed(&self) -> Vec<u8> {
        let m = MatrixFloat {
            data: self.data.clone(),
            shape: Some(MatrixShape { dims: vec![self.height as i32, self.width as i32, self.channels as i32] }),
        };
        let mut enc = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        // Writing into a Vec cannot fail.
        let _ = std::io::Write::write_all(&mut enc, &m.encode_to_vec());
        enc.finish().unwrap_or_default()
    }

    /// Decompress and decode a `MatrixFloat` of `channels` channels; `what` names it in errors.
    pub fn from_compressed(bytes: &[u8], channels: usize, path: &Path, what: &str) -> Result<Matrix> {
        let mut raw = Vec::new();
        flate2::read::ZlibDecoder::new(bytes)
            .take(MAX_DECOMPRESSED + 1)
            .read_to_end(&mut raw)
            .map_err(|e| Error::data(path, format!("{what}: zlib: {e}")))?;
        if raw.len() as u64 > MAX_DECOMPRESSED {
            return Err(Error::data(path, format!("{what}: decompresses to more than {MAX_DECOMPRESSED} bytes")));
        }
        let m: MatrixFloat = proto::decode(&raw, path, what)?;
        Matrix::from_proto(m, channels, path, what)
    }

    pub fn from_proto(m: MatrixFloat, channels: usize, path: &Path, what: &str) -> Result<Matrix> {
        let dims = m.shape.map(|s| s.dims).unwrap_or_default();
        let bad = |msg: String| Error::data(path, format!("{what}: {msg}"));
        if dims.len() != 3 || dims.iter().any(|&d| d <= 0) {
            return Err(bad(format!("shape {dims:?} is not [H, W, C] with positive sizes")));
        }
        let (h, w, c) = (dims[0] as usize, dims[1] as usize, dims[2] as usize);
        if c < channels {
            return Err(bad(format!("shape {dims:?} has {c} channels, {channels} needed")));
        }
        let n = h.checked_mul(w).and_then(|x| x.checked_mul(c));
        if n != Some(m.data.len()) {
            return Err(bad(format!("shape {dims:?} does not match {} values", m.data.len())));
        }
        Ok(Matrix { height: h, width: w, channels: c, data: m.data })
    }
}

/// Row inclinations of a laser in image row order (row 0 = highest), as Waymo computes them.
pub fn row_inclinations(
    beam_inclinations: &[f64],
    min: f64,
    max: f64,
    height: usize,
    path: &Path,
    what: &str,
) -> Result<Vec<f64>> {
    let mut inc: Vec<f64> = if beam_inclinations.is_empty() {
        (0..height).map(|i| min + (i as f64 + 0.5) / height as f64 * (max - min)).collect()
    } else if beam_inclinations.len() == height {
        beam_inclinations.to_vec()
    } else {
        return Err(Error::data(
            path,
            format!("{what}: {} beam inclinations for a range image of {height} rows", beam_inclinations.len()),
        ));
    };
    inc.reverse();
    Ok(inc)
}

/// Per-laser geometry needed to convert between range image pixels and points.
#[derive(Debug, Clone)]
pub struct LaserGeometry {
    /// Sensor → vehicle.
    pub extrinsic: Mat4,
    /// Inclination of each row, row 0 first (highest).
    pub inclinations: Vec<f64>,
}

impl LaserGeometry {
    pub fn az_correction(&self) -> f64 {
        self.extrinsic[1][0].atan2(self.extrinsic[0][0])
    }
    /// Azimuth of column `col` in the sensor frame.
    pub fn azimuth(&self, col: usize, width: usize) -> f64 {
        let ratio = (width as f64 - col as f64 - 0.5) / width as f64;
        (ratio * 2.0 - 1.0) * PI - self.az_correction()
    }
}

/// A decoded LiDAR return in the vehicle frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarPoint {
    pub xyz: [f32; 3],
    pub range: f32,
    /// Raw Waymo intensity (not normalised).
    pub intensity: f32,
    pub elongation: f32,
    pub in_nlz: bool,
    /// `LaserName.Name`.
    pub laser: u8,
    /// 0 = first return, 1 = second.
    pub ret: u8,
    pub row: u16,
    pub col: u16,
}

/// Transform of a pixel pose (roll, pitch, yaw, x, y, z): `[Rz(yaw) Ry(pitch) Rx(roll) | t]`.
pub fn pose_from_rpy_xyz(v: &[f32]) -> Mat4 {
    let (roll, pitch, yaw) = (v[0] as f64, v[1] as f64, v[2] as f64);
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, v[3] as f64],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, v[4] as f64],
        [-sp, cp * sr, cp * cr, v[5] as f64],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

#[inline]
pub fn apply(m: &Mat4, p: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3],
        m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3],
        m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3],
    ]
}

/// `a · b`.
pub fn mat_mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

/// Inverse of a rigid transform `[R | t]` (`[Rᵀ | −Rᵀ t]`), as the toolkit's `tf.linalg.inv` of a pose.
pub fn rigid_inverse(m: &Mat4) -> Mat4 {
    let mut inv = [[0.0; 4]; 4];
    for r in 0..3 {
        for c in 0..3 {
            inv[r][c] = m[c][r];
        }
        inv[r][3] = -(m[0][r] * m[0][3] + m[1][r] * m[1][3] + m[2][r] * m[2][3]);
    }
    inv[3][3] = 1.0;
    inv
}

/// Per-pixel pose of the TOP laser, with the frame pose it is relative to.
pub struct PixelPoses<'a> {
    /// `[H, W, 6]` (roll, pitch, yaw, x, y, z): vehicle → global at each pixel's time.
    pub poses: &'a Matrix,
    /// The frame's vehicle → global pose.
    pub frame_pose: &'a Mat4,
}

/// Convert one range image into vehicle-frame points, appending to `out`; returns the number appended.
pub fn range_image_to_points(
    ri: &Matrix,
    geom: &LaserGeometry,
    pixel_poses: Option<&PixelPoses>,
    laser: u8,
    ret: u8,
    out: &mut Vec<LidarPoint>,
    path: &Path,
) -> Result<usize> {
    let what = format!("laser {} return {}", proto::laser_name(laser as i32), ret + 1);
    if ri.channels < 4 {
        return Err(Error::data(path, format!("{what}: range image has {} channels, 4 needed", ri.channels)));
    }
    if geom.inclinations.len() != ri.height {
        return Err(Error::data(path, format!("{what}: {} inclinations for {} rows", geom.inclinations.len(), ri.height)));
    }
    if let Some(pp) = pixel_poses {
        if pp.poses.height != ri.height || pp.poses.width != ri.width || pp.poses.channels < 6 {
            return Err(Error::data(
                path,
                format!(
                    "{what}: pixel pose image is {}x{}x{}, range image {}x{}",
                    pp.poses.height, pp.poses.width, pp.poses.channels, ri.height, ri.width
                ),
            ));
        }
    }
    let world_to_frame = pixel_poses.map(|pp| rigid_inverse(pp.frame_pose));
    let azimuths: Vec<(f64, f64)> = (0..ri.width).map(|c| geom.azimuth(c, ri.width).sin_cos()).collect();
    let start = out.len();
    for (row, &inc) in geom.inclinations.iter().enumerate() {
        let (si, ci) = inc.sin_cos();
        for (col, &(sa, ca)) in azimuths.iter().enumerate() {
            let px = ri.at(row, col);
            let range = px[0];
            // No return (range <= 0), NaN or infinite.
            if !range.is_finite() || range <= 0.0 {
                continue;
            }
            let r = range as f64;
            let sensor = [ca * ci * r, sa * ci * r, si * r];
            let mut p = apply(&geom.extrinsic, sensor);
            if let (Some(pp), Some(w2f)) = (pixel_poses, world_to_frame.as_ref()) {
                let pose = pose_from_rpy_xyz(pp.poses.at(row, col));
                p = apply(w2f, apply(&pose, p));
            }
            let xyz = [p[0] as f32, p[1] as f32, p[2] as f32];
            // A huge finite range, extrinsic or pixel pose puts the point out of range: dropped.
            if !crate::geom::voxel::plausible(xyz) {
                continue;
            }
            out.push(LidarPoint {
                xyz,
                range,
                intensity: px[1],
                elongation: px[2],
                in_nlz: px[3] == 1.0,
                laser,
                ret,
                row: row as u16,
                col: col as u16,
            });
        }
    }
    Ok(out.len() - start)
}

/// Pixel `(row, col)` a sensor-frame direction falls in, or None outside the beam fan.
pub fn pixel_of(geom: &LaserGeometry, sensor: [f64; 3], width: usize) -> Option<(usize, usize)> {
    let (row, col, off) = nearest_pixel(geom, sensor, width)?;
    // Reject directions more than one row spacing beyond the fan.
    let n = geom.inclinations.len();
    let spacing = if n > 1 { (geom.inclinations[0] - geom.inclinations[n - 1]).abs() / (n - 1) as f64 } else { 0.02 };
    (off <= spacing).then_some((row, col))
}

/// Nearest pixel of a direction and its inclination offset from that row (radians).
fn nearest_pixel(geom: &LaserGeometry, sensor: [f64; 3], width: usize) -> Option<(usize, usize, f64)> {
    let r = (sensor[0] * sensor[0] + sensor[1] * sensor[1] + sensor[2] * sensor[2]).sqrt();
    if r.is_nan() || r <= 0.0 || width == 0 || geom.inclinations.is_empty() {
        return None;
    }
    let inc = (sensor[2] / r).clamp(-1.0, 1.0).asin();
    let az = sensor[1].atan2(sensor[0]);
    // Invert az = (2 ratio − 1) π − az_correction, then ratio = (W − c − 0.5) / W.
    let ratio = ((az + geom.az_correction() + PI) / (2.0 * PI)).rem_euclid(1.0);
    let col = ((width as f64 - 0.5 - ratio * width as f64).round() as i64).rem_euclid(width as i64) as usize;
    let (row, off) = geom.inclinations.iter().enumerate().map(|(i, v)| (i, (v - inc).abs())).fold((0, f64::INFINITY), |a, b| {
        if b.1 < a.1 {
            b
        } else {
            a
        }
    });
    Some((row, col, off))
}

/// What [`points_to_range_image`] did with its input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EncodeStats {
    pub written: usize,
    /// Points outside the beam fan (or at the sensor origin).
    pub outside: usize,
    /// Points that landed on an already filled pixel (the nearer one is kept).
    pub collisions: usize,
}

/// The forward direction: write vehicle-frame points (xyz, intensity, elongation) into an `[H, W, 4]`
/// range image of this laser. With pixel poses the point is first taken to the global frame by the
/// frame pose and then into the vehicle frame of its pixel's time (pixel found iteratively, 3 passes).
pub fn points_to_range_image(
    points: &[([f64; 3], f32, f32)],
    geom: &LaserGeometry,
    height: usize,
    width: usize,
    pixel_poses: Option<&PixelPoses>,
) -> (Matrix, EncodeStats) {
    let mut img = Matrix::zeros(height, width, 4);
    let mut stats = EncodeStats::default();
    let sensor_from_vehicle = rigid_inverse(&geom.extrinsic);
    for &(p, intensity, elongation) in points {
        let mut sensor = apply(&sensor_from_vehicle, p);
        if let Some(pp) = pixel_poses {
            // The pixel (hence its pose) depends on the direction seen from that pose: iterate from the
            // frame pose's guess.
            let global = apply(pp.frame_pose, p);
            for _ in 0..3 {
                let Some((r, c, _)) = nearest_pixel(geom, sensor, width) else { break };
                let vehicle_then = apply(&rigid_inverse(&pose_from_rpy_xyz(pp.poses.at(r, c))), global);
                sensor = apply(&sensor_from_vehicle, vehicle_then);
            }
        }
        let Some((r, c)) = pixel_of(geom, sensor, width) else {
            stats.outside += 1;
            continue;
        };
        let range = (sensor[0] * sensor[0] + sensor[1] * sensor[1] + sensor[2] * sensor[2]).sqrt() as f32;
        let px = img.at_mut(r, c);
        if px[0] > 0.0 {
            stats.collisions += 1;
            if px[0] <= range {
                continue;
            }
        } else {
            stats.written += 1;
        }
        px.copy_from_slice(&[range, intensity, elongation, 0.0]);
    }
    (img, stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ID: Mat4 = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

    fn yawed(yaw: f64, t: [f64; 3]) -> Mat4 {
        let (s, c) = yaw.sin_cos();
        [[c, -s, 0.0, t[0]], [s, c, 0.0, t[1]], [0.0, 0.0, 1.0, t[2]], [0.0, 0.0, 0.0, 1.0]]
    }

    #[test]
    fn uniform_inclinations_are_pixel_centres_reversed() {
        let inc = row_inclinations(&[], -0.4, 0.0, 4, Path::new("x"), "t").unwrap();
        for (a, e) in inc.iter().zip([-0.05, -0.15, -0.25, -0.35]) {
            assert!((a - e).abs() < 1e-12, "{inc:?}");
        }
        let explicit = row_inclinations(&[-0.3, -0.1, 0.04], 0.0, 0.0, 3, Path::new("x"), "t").unwrap();
        assert_eq!(explicit, vec![0.04, -0.1, -0.3]);
        assert!(row_inclinations(&[0.1], 0.0, 0.0, 2, Path::new("x"), "t").is_err());
    }

    #[test]
    fn hand_checked_pixels() {
        // W = 4, identity extrinsic: columns sit at azimuths 3π/4, π/4, −π/4, −3π/4.
        let g = LaserGeometry { extrinsic: ID, inclinations: vec![0.0, -0.5] };
        let az: Vec<f64> = (0..4).map(|c| g.azimuth(c, 4)).collect();
        for (a, e) in az.iter().zip([0.75 * PI, 0.25 * PI, -0.25 * PI, -0.75 * PI]) {
            assert!((a - e).abs() < 1e-12, "{az:?}");
        }
        let mut ri = Matrix::zeros(2, 4, 4);
        ri.at_mut(0, 1).copy_from_slice(&[10.0, 2.0, 0.5, 1.0]); // azimuth π/4, inclination 0
        ri.at_mut(1, 2).copy_from_slice(&[4.0, 0.0, 0.0, 0.0]); // azimuth −π/4, inclination −0.5
        ri.at_mut(1, 3).copy_from_slice(&[-1.0, 0.0, 0.0, 0.0]); // no return
        let mut pts = Vec::new();
        assert_eq!(range_image_to_points(&ri, &g, None, 1, 0, &mut pts, Path::new("x")).unwrap(), 2);
        let h = 10.0 / 2f64.sqrt();
        assert!((pts[0].xyz[0] as f64 - h).abs() < 1e-5 && (pts[0].xyz[1] as f64 - h).abs() < 1e-5);
        assert!(pts[0].xyz[2].abs() < 1e-6 && pts[0].in_nlz && pts[0].intensity == 2.0 && pts[0].elongation == 0.5);
        let (s, c) = (-0.5f64).sin_cos();
        let e = [4.0 * c / 2f64.sqrt(), -4.0 * c / 2f64.sqrt(), 4.0 * s];
        for k in 0..3 {
            assert!((pts[1].xyz[k] as f64 - e[k]).abs() < 1e-5, "{:?} vs {e:?}", pts[1].xyz);
        }

        // A sensor yawed by +π/2 and mounted at (1, 0, 2): column azimuths are shifted by −π/2 in the sensor
        // frame, so in the vehicle frame column 1 still looks along azimuth π/4 and the origin moves.
        let g2 = LaserGeometry { extrinsic: yawed(PI / 2.0, [1.0, 0.0, 2.0]), inclinations: vec![0.0, -0.5] };
        let mut pts2 = Vec::new();
        range_image_to_points(&ri, &g2, None, 1, 0, &mut pts2, Path::new("x")).unwrap();
        assert!((pts2[0].xyz[0] as f64 - (1.0 + h)).abs() < 1e-5, "{:?}", pts2[0]);
        assert!((pts2[0].xyz[1] as f64 - h).abs() < 1e-5 && (pts2[0].xyz[2] - 2.0).abs() < 1e-5);
    }

    /// Round trip: for every pixel of a 64×360 image, a point is placed at that pixel's centre direction
    /// (computed independently from the row inclination and column azimuth formulas) at a known range, in the
    /// vehicle frame of a yawed, offset sensor; the forward encoder must put it back in that same pixel with
    /// the same range (|Δr| < 1e-4 m), and decoding the image must reproduce every point (|Δxyz| < 1e-3 m).
    /// Then the same with per-pixel vehicle poses (the vehicle moving 10 m/s along x and turning during the
    /// sweep), relative to a frame pose that is not the identity.
    #[test]
    fn round_trip_known_geometry_with_and_without_pixel_poses() {
        let (h, w) = (64, 360);
        let inc = row_inclinations(&[], -0.3128, 0.0423, h, Path::new("x"), "t").unwrap();
        let geom = LaserGeometry { extrinsic: yawed(0.0123, [1.43, 0.0, 2.184]), inclinations: inc.clone() };
        let frame_pose = yawed(0.7, [100.0, -20.0, 3.0]);
        let mut pose_img = Matrix::zeros(h, w, 6);
        for r in 0..h {
            for c in 0..w {
                let t = c as f64 / w as f64 * 0.1; // time within the sweep, seconds
                let g = apply(&frame_pose, [10.0 * (t - 0.05), 0.0, 0.0]);
                pose_img.at_mut(r, c).copy_from_slice(&[
                    0.001,
                    -0.002,
                    (0.7 + 0.2 * (t - 0.05)) as f32,
                    g[0] as f32,
                    g[1] as f32,
                    g[2] as f32,
                ]);
            }
        }
        for with_pose in [false, true] {
            let pp = PixelPoses { poses: &pose_img, frame_pose: &frame_pose };
            let pp = with_pose.then_some(&pp);
            let mut expected = Vec::new();
            let mut input = Vec::new();
            for (r, &inc_r) in inc.iter().enumerate() {
                for c in 0..w {
                    let range = 2.0 + ((r * 7 + c * 13) % 70) as f64;
                    let (si, ci) = inc_r.sin_cos();
                    let (sa, ca) = geom.azimuth(c, w).sin_cos();
                    let mut v = apply(&geom.extrinsic, [range * ca * ci, range * sa * ci, range * si]);
                    if let Some(pp) = pp {
                        let g = apply(&pose_from_rpy_xyz(pp.poses.at(r, c)), v);
                        v = apply(&rigid_inverse(pp.frame_pose), g);
                    }
                    expected.push((r, c, range, v));
                    input.push((v, r as f32, c as f32));
                }
            }
            let (img, stats) = points_to_range_image(&input, &geom, h, w, pp);
            assert_eq!(stats, EncodeStats { written: h * w, outside: 0, collisions: 0 }, "pose={with_pose}");
            for &(r, c, range, _) in &expected {
                let px = img.at(r, c);
                assert!((px[0] as f64 - range).abs() < 1e-4 && px[1] == r as f32 && px[2] == c as f32);
            }
            // Through the stored form (zlib MatrixFloat) and back.
            let img = Matrix::from_compressed(&img.to_compressed(), 4, Path::new("x"), "t").unwrap();
            let mut pts = Vec::new();
            range_image_to_points(&img, &geom, pp, 1, 0, &mut pts, Path::new("x")).unwrap();
            assert_eq!(pts.len(), h * w);
            for (p, &(r, c, _, v)) in pts.iter().zip(&expected) {
                assert_eq!((p.row as usize, p.col as usize), (r, c));
                for k in 0..3 {
                    assert!((p.xyz[k] as f64 - v[k]).abs() < 1e-3, "pose={with_pose} ({r},{c}): {:?} vs {v:?}", p.xyz);
                }
            }
        }
    }

    #[test]
    fn bad_matrices_are_errors() {
        let p = Path::new("f.tfrecord");
        assert!(Matrix::from_compressed(b"not zlib", 4, p, "ri").unwrap_err().to_string().contains("f.tfrecord"));
        let m = MatrixFloat { data: vec![1.0; 5], shape: Some(MatrixShape { dims: vec![2, 2, 4] }) };
        assert!(Matrix::from_proto(m, 4, p, "ri").is_err());
        let m = MatrixFloat { data: vec![], shape: Some(MatrixShape { dims: vec![i32::MAX, i32::MAX, 4] }) };
        assert!(Matrix::from_proto(m, 4, p, "ri").is_err());
    }
}
