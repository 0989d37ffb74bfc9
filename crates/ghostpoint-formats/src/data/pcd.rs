//! nuScenes `.pcd.bin` point files: little-endian float32 rows of `x, y, z, intensity, ring`
//! (20 bytes a point), in the LiDAR frame. Reading validates the size, drops non-finite points (and
//! points beyond ±4096 m) with
//! a counted warning, and never panics on a bad file.
use crate::error::{Error, IoContext, Result};
use std::io::Read;
use std::path::Path;

/// Floats per point in a nuScenes `.pcd.bin`.
pub const PCD_FLOATS: usize = 5;
pub const PCD_STRIDE: usize = PCD_FLOATS * 4;

/// What reading one file found besides the points.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct PcdStats {
    /// Points in the file.
    pub points: usize,
    /// Rows dropped because a value was NaN or infinite, or x / y / z lay beyond
    /// ±[`MAX_COORD_M`](crate::geom::voxel::MAX_COORD_M) (e.g. 1e30).
    pub non_finite: usize,
}

/// Decode `.pcd.bin` bytes into `out` (rows `[x, y, z, intensity, ring]`), appending.
pub fn decode_into(path: &Path, bytes: &[u8], out: &mut Vec<[f32; PCD_FLOATS]>) -> Result<PcdStats> {
    if bytes.len() % PCD_STRIDE != 0 {
        return Err(Error::data(
            path,
            format!(
                "truncated .pcd.bin: {} bytes is not a multiple of {PCD_STRIDE} (5 float32 per point); the last {} bytes are a partial point",
                bytes.len(),
                bytes.len() % PCD_STRIDE
            ),
        ));
    }
    let n = bytes.len() / PCD_STRIDE;
    out.reserve(n);
    let mut non_finite = 0;
    for row in bytes.chunks_exact(PCD_STRIDE) {
        let mut p = [0f32; PCD_FLOATS];
        for (k, v) in p.iter_mut().enumerate() {
            *v = f32::from_le_bytes([row[4 * k], row[4 * k + 1], row[4 * k + 2], row[4 * k + 3]]);
        }
        if row_kept(&p) {
            out.push(p);
        } else {
            non_finite += 1;
        }
    }
    Ok(PcdStats { points: n, non_finite })
}

/// Whether a decoded row is kept: every value finite and x, y, z within ±4096 m.
pub fn row_kept(p: &[f32; PCD_FLOATS]) -> bool {
    p.iter().all(|v| v.is_finite()) && crate::geom::voxel::plausible([p[0], p[1], p[2]])
}

/// Read a `.pcd.bin` file, appending its finite rows to `out`.
pub fn read_into(path: &Path, out: &mut Vec<[f32; PCD_FLOATS]>, buf: &mut Vec<u8>) -> Result<PcdStats> {
    buf.clear();
    let mut f = std::fs::File::open(path).at(path)?;
    f.read_to_end(buf).at(path)?;
    decode_into(path, buf, out)
}

/// Read a `.pcd.bin` file.
pub fn read(path: &Path) -> Result<(Vec<[f32; PCD_FLOATS]>, PcdStats)> {
    let mut out = Vec::new();
    let stats = read_into(path, &mut out, &mut Vec::new())?;
    Ok((out, stats))
}

/// Encode rows as `.pcd.bin` bytes.
pub fn encode(points: &[[f32; PCD_FLOATS]]) -> Vec<u8> {
    let mut b = Vec::with_capacity(points.len() * PCD_STRIDE);
    for p in points {
        for v in p {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_truncation_and_non_finite() {
        let pts = vec![
            [1.0, 2.0, 3.0, 40.0, 5.0],
            [f32::NAN, 0.0, 0.0, 0.0, 0.0],
            [-1.0, 0.5, 0.25, 255.0, 31.0],
            [1e30, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, f32::INFINITY, 0.0, 0.0],
        ];
        let bytes = encode(&pts);
        let mut out = Vec::new();
        let st = decode_into(Path::new("x.pcd.bin"), &bytes, &mut out).unwrap();
        assert_eq!(st, PcdStats { points: 5, non_finite: 3 });
        assert_eq!(out, vec![pts[0], pts[2]]);
        let err = decode_into(Path::new("cut.pcd.bin"), &bytes[..bytes.len() - 3], &mut out).unwrap_err().to_string();
        assert!(err.contains("cut.pcd.bin") && err.contains("not a multiple of 20"), "{err}");
        let mut empty = Vec::new();
        assert_eq!(decode_into(Path::new("e"), &[], &mut empty).unwrap().points, 0);
    }
}
