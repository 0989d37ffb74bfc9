//! Multi-sweep merging: a keyframe plus up to N−1 earlier sweeps (followed through `prev` links),
//! each moved into the keyframe's LiDAR frame through its calibration and ego pose:
//! `ref_lidar ← ref_ego ← global ← sweep_ego ← sweep_lidar`, with a time-lag channel
//! `Δt = t_key − t_sweep` in seconds, as the devkit's `LidarPointCloud.from_file_multisweep` does.
//!
//! Difference from the devkit (documented choice, as CenterPoint): points within the ±1 m square
//! around the sensor are removed from the earlier sweeps only; the keyframe keeps every point, so that
//! per-point lidarseg / panoptic labels stay aligned with it.
use super::db::NuScenesDb;
use crate::data::pcd::{self, PCD_FLOATS};
use crate::data::scan::Point;
use crate::error::Result;
use crate::geom::transform::Pose;
use std::path::PathBuf;

/// One sweep to merge: its file, its transform into the reference LiDAR frame, its time lag.
#[derive(Debug, Clone)]
pub struct SweepRef {
    pub path: PathBuf,
    /// Row-major 3×4 `sweep LiDAR → keyframe LiDAR`.
    pub to_ref: [[f32; 4]; 3],
    /// Seconds before the keyframe (0 for the keyframe).
    pub dt: f32,
    pub is_key: bool,
}

/// The keyframe `key_sd` (a LIDAR_TOP sample_data row) and up to `nsweeps − 1` earlier sweeps.
pub fn sweep_chain(db: &NuScenesDb, key_sd: usize, nsweeps: usize) -> Result<Vec<SweepRef>> {
    let key = &db.sample_data[key_sd];
    let ref_from_global: Pose = db.ego_pose_of(key).compose(&db.calib_of(key)).inverse();
    let mut out = Vec::with_capacity(nsweeps.max(1));
    let mut cur = key_sd;
    for k in 0..nsweeps.max(1) {
        let sd = &db.sample_data[cur];
        let to_ref = if k == 0 { Pose::IDENTITY } else { ref_from_global.compose(&db.ego_pose_of(sd).compose(&db.calib_of(sd))) };
        out.push(SweepRef {
            path: db.dataroot.join(&sd.filename),
            to_ref: to_ref.to_affine_f32(),
            dt: ((key.timestamp - sd.timestamp) as f64 * 1e-6) as f32,
            is_key: k == 0,
        });
        if sd.prev.is_empty() {
            break;
        }
        cur = db.idx.sample_data[&sd.prev];
    }
    Ok(out)
}

/// What a merge found.
#[derive(Debug, Default, Clone, Copy)]
pub struct MergeStats {
    pub key_points: usize,
    pub non_finite: usize,
    pub removed_close: usize,
}

/// Reusable buffers so that merging allocates nothing in steady state.
#[derive(Default)]
pub struct MergeBuffers {
    bytes: Vec<u8>,
    rows: Vec<[f32; PCD_FLOATS]>,
}

/// Merge the sweeps into `out` as features `[x, y, z, intensity/255, Δt]` and `ring` (keyframe first).
/// Returns stats; `key_rows_kept` receives, for the keyframe, which file rows were kept (finite).
pub fn merge(
    sweeps: &[SweepRef],
    out: &mut Vec<Point>,
    ring: &mut Vec<u8>,
    key_dropped_rows: &mut Vec<usize>,
    buf: &mut MergeBuffers,
) -> Result<MergeStats> {
    out.clear();
    ring.clear();
    key_dropped_rows.clear();
    let mut stats = MergeStats::default();
    for s in sweeps {
        buf.rows.clear();
        buf.bytes.clear();
        let st = {
            use std::io::Read;
            let mut f = std::fs::File::open(&s.path).map_err(|e| crate::Error::io(&s.path, e))?;
            f.read_to_end(&mut buf.bytes).map_err(|e| crate::Error::io(&s.path, e))?;
            decode_rows(&s.path, &buf.bytes, &mut buf.rows, if s.is_key { Some(key_dropped_rows) } else { None })?
        };
        stats.non_finite += st.non_finite;
        if s.is_key {
            stats.key_points = buf.rows.len();
        }
        let m = &s.to_ref;
        out.reserve(buf.rows.len());
        ring.reserve(buf.rows.len());
        for p in &buf.rows {
            if !s.is_key && p[0].abs() < 1.0 && p[1].abs() < 1.0 {
                stats.removed_close += 1;
                continue;
            }
            let x = m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3];
            let y = m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3];
            let z = m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3];
            // A sweep's pose can carry it out of range; the keyframe stays row-aligned with its labels.
            if !s.is_key && !crate::geom::voxel::plausible([x, y, z]) {
                stats.non_finite += 1;
                continue;
            }
            out.push([x, y, z, p[3] * (1.0 / 255.0), s.dt]);
            ring.push(p[4].clamp(0.0, 255.0) as u8);
        }
    }
    Ok(stats)
}

/// Decode rows, recording which rows were dropped as non-finite or out of range (for label alignment).
fn decode_rows(
    path: &std::path::Path,
    bytes: &[u8],
    rows: &mut Vec<[f32; PCD_FLOATS]>,
    dropped: Option<&mut Vec<usize>>,
) -> Result<pcd::PcdStats> {
    let st = pcd::decode_into(path, bytes, rows)?;
    if st.non_finite > 0 {
        if let Some(d) = dropped {
            for (i, row) in bytes.chunks_exact(pcd::PCD_STRIDE).enumerate() {
                let mut p = [0f32; PCD_FLOATS];
                for (k, b) in row.chunks_exact(4).enumerate() {
                    p[k] = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                }
                if !pcd::row_kept(&p) {
                    d.push(i);
                }
            }
        }
    }
    Ok(st)
}
