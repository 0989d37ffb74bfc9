//! The typed input of PTv3: grid-sampled points of B samples concatenated along the point axis.
use crate::error::{Error, Result};
use crate::geom::hash::FxHashSet;
use crate::nn::voxel::MAX_BATCH;
use tch::{Device, Kind, Tensor};

/// Points after grid sampling (one point per occupied 0.05 m voxel), B samples concatenated.
///
/// Grid coordinates may be either Pointcept's per-sample `floor(p/size) − min` (all ≥ 0) or absolute
/// cells in any fixed frame (e.g. `floor((p − range_min)/size)`, possibly negative). The model works
/// in a local frame shifted by a batch-wide origin aligned to the coarsest stride, so pooled cells are
/// `floor(grid / 2^s)` in the caller's frame either way, and outputs report coordinates in that frame.
#[derive(Debug)]
pub struct PointBatch {
    /// `[N, C_in]` float32 features (ours: `[x, y, z, intensity/255, Δt]`).
    pub feat: Tensor,
    /// `[N, 3]` float32 coordinates in metres (mean-pooled to voxel centres).
    pub coord: Tensor,
    /// `[N, 3]` int64 grid coordinates, caller's frame.
    pub grid: Tensor,
    /// `[N]` int64 sample index of each point.
    pub batch: Tensor,
    /// Pointcept offsets: cumulative point counts, length B, last = N.
    pub offsets: Vec<usize>,
    /// Host copies used for serialization and kernel maps.
    pub grid_host: Vec<[i64; 3]>,
    pub batch_host: Vec<i64>,
    /// One random key per sample (a scan view's identity in the run): drop path then draws each
    /// sample's mask from its own key, so a sample's masks do not depend on its batch-mates (data
    /// parallelism splits batches across ranks). `None`: one stream over all rows.
    pub keys: Option<std::rc::Rc<[u64]>>,
}

impl PointBatch {
    /// From our 5-channel points `[x, y, z, intensity/255, Δt]`; `coord` = the first three.
    pub fn from_parts(points: &[[f32; 5]], grid: &[[i32; 3]], offsets: &[usize], device: Device) -> Result<Self> {
        let feat: Vec<f32> = points.iter().flatten().copied().collect();
        let coord: Vec<[f32; 3]> = points.iter().map(|p| [p[0], p[1], p[2]]).collect();
        Self::from_rows(&feat, 5, &coord, grid, offsets, device)
    }

    /// General form: `feat` row-major `[N, channels]`, `coord [N]`, `grid [N]`, `offsets` (cumulative,
    /// length B, last = N, strictly increasing: empty samples are refused). Rejects non-finite values
    /// and duplicate voxels within a sample (PTv3 expects grid-sampled input: duplicates would make
    /// the kernel maps and the curve order ambiguous).
    pub fn from_rows(
        feat: &[f32],
        channels: usize,
        coord: &[[f32; 3]],
        grid: &[[i32; 3]],
        offsets: &[usize],
        device: Device,
    ) -> Result<Self> {
        let n = grid.len();
        let src = "point batch";
        if channels == 0 || feat.len() != n * channels || coord.len() != n {
            return Err(Error::data(
                src,
                format!("{} feature values for {n} points × {channels} channels, {} coordinates", feat.len(), coord.len()),
            ));
        }
        if offsets.is_empty() || offsets.len() > MAX_BATCH || *offsets.last().unwrap_or(&0) != n {
            return Err(Error::data(
                src,
                format!("offsets {offsets:?} must be cumulative counts ending at N = {n} (1 to {MAX_BATCH} samples)"),
            ));
        }
        let mut batch_host = Vec::with_capacity(n);
        let mut prev = 0usize;
        for (b, &o) in offsets.iter().enumerate() {
            if o <= prev {
                return Err(Error::data(src, format!("sample {b} is empty or offsets decrease (offsets {offsets:?})")));
            }
            batch_host.extend(std::iter::repeat_n(b as i64, o - prev));
            prev = o;
        }
        if let Some(i) = feat.iter().position(|v| !v.is_finite()) {
            return Err(Error::data(src, format!("non-finite feature at point {}, channel {}", i / channels, i % channels)));
        }
        if let Some(i) = coord.iter().position(|c| c.iter().any(|v| !v.is_finite())) {
            return Err(Error::data(src, format!("non-finite coordinate at point {i}")));
        }
        let mut seen: FxHashSet<(i64, [i32; 3])> = FxHashSet::default();
        seen.reserve(n);
        for (i, g) in grid.iter().enumerate() {
            if !seen.insert((batch_host[i], *g)) {
                return Err(Error::data(
                    src,
                    format!("sample {}: voxel {g:?} occurs twice (point {i}); grid-sample first", batch_host[i]),
                ));
            }
        }
        let grid_host: Vec<[i64; 3]> = grid.iter().map(|g| [g[0] as i64, g[1] as i64, g[2] as i64]).collect();
        let flat_grid: Vec<i64> = grid_host.iter().flatten().copied().collect();
        let flat_coord: Vec<f32> = coord.iter().flatten().copied().collect();
        Ok(PointBatch {
            feat: Tensor::f_from_slice(feat)?.f_view([n as i64, channels as i64])?.f_to_device(device)?,
            coord: Tensor::f_from_slice(&flat_coord)?.f_view([n as i64, 3])?.f_to_device(device)?,
            grid: Tensor::f_from_slice(&flat_grid)?.f_view([n as i64, 3])?.f_to_device(device)?,
            batch: Tensor::f_from_slice(&batch_host)?.f_to_device(device)?,
            offsets: offsets.to_vec(),
            grid_host,
            batch_host,
            keys: None,
        })
    }

    /// One sweep `[x, y, z, intensity (0–255), …]` preprocessed as Pointcept's nuScenes pipeline
    /// (GridSample, train mode, `hash_type: fnv` irrelevant here): `grid = floor((xyz − min xyz) / cell)`
    /// in float64 from the float32 coordinates, the first point of each voxel in file order (kept
    /// points stay in file order), features `[x, y, z, intensity / 255]` (4 channels), one sample.
    /// Bit-exact against the reference fixture's input (`tests/reference_fixtures.rs`).
    pub fn pointcept_grid_sample(points: &[[f32; 5]], cell: f64, device: Device) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::data("sweep", "no points"));
        }
        let mut min = [f64::INFINITY; 3];
        for p in points {
            for a in 0..3 {
                min[a] = min[a].min(p[a] as f64);
            }
        }
        let mut seen: FxHashSet<[i32; 3]> = FxHashSet::default();
        let (mut feat, mut coord, mut grid) = (Vec::new(), Vec::new(), Vec::new());
        for p in points {
            let g = [0, 1, 2].map(|a| ((p[a] as f64 - min[a]) / cell).floor() as i32);
            if seen.insert(g) {
                feat.extend_from_slice(&[p[0], p[1], p[2], p[3] / 255.0]);
                coord.push([p[0], p[1], p[2]]);
                grid.push(g);
            }
        }
        Self::from_rows(&feat, 4, &coord, &grid, &[grid.len()], device)
    }

    /// The batch with one drop-path key per sample ([`PointBatch::keys`]).
    pub fn with_keys(mut self, keys: &[u64]) -> Result<Self> {
        if keys.len() != self.num_samples() {
            return Err(Error::runtime(format!("{} sample keys for {} samples", keys.len(), self.num_samples())));
        }
        self.keys = Some(keys.into());
        Ok(self)
    }

    pub fn len(&self) -> usize {
        self.grid_host.len()
    }
    pub fn is_empty(&self) -> bool {
        self.grid_host.is_empty()
    }
    pub fn num_samples(&self) -> usize {
        self.offsets.len()
    }
    pub fn channels(&self) -> i64 {
        self.feat.size()[1]
    }
    pub fn device(&self) -> Device {
        self.feat.device()
    }
    /// Points per sample.
    pub fn counts(&self) -> Vec<i64> {
        let mut prev = 0;
        self.offsets
            .iter()
            .map(|&o| {
                let c = (o - prev) as i64;
                prev = o;
                c
            })
            .collect()
    }
    /// The same batch with rows permuted (`perm[j]` = old row of new row `j`); for invariance tests.
    pub fn permuted_within_samples(&self, perm: &[usize]) -> Result<Self> {
        let feat = self.feat.f_to_device(Device::Cpu)?.f_to_kind(Kind::Float)?;
        let c = feat.size()[1] as usize;
        let f: Vec<f32> = Vec::try_from(&feat.f_view([-1])?)?;
        let co: Vec<f32> = Vec::try_from(&self.coord.f_to_device(Device::Cpu)?.f_view([-1])?)?;
        let mut nf = Vec::with_capacity(f.len());
        let mut nc = Vec::new();
        let mut ng = Vec::new();
        for (j, &i) in perm.iter().enumerate() {
            if self.batch_host[i] != self.batch_host[j] {
                return Err(Error::runtime("permutation must keep every point in its sample"));
            }
            nf.extend_from_slice(&f[i * c..(i + 1) * c]);
            nc.push([co[3 * i], co[3 * i + 1], co[3 * i + 2]]);
            let g = self.grid_host[i];
            ng.push([g[0] as i32, g[1] as i32, g[2] as i32]);
        }
        Ok(PointBatch { keys: self.keys.clone(), ..Self::from_rows(&nf, c, &nc, &ng, &self.offsets, self.device())? })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_parts_validates_user_data() {
        let pts = [[0.0f32, 0.0, 0.0, 0.5, 0.0], [0.1, 0.0, 0.0, 0.2, 0.0], [1.0, 1.0, 1.0, 0.1, 0.05]];
        let grid = [[0, 0, 0], [2, 0, 0], [0, 0, 0]];
        let b = PointBatch::from_parts(&pts, &grid, &[2, 3], Device::Cpu).unwrap();
        assert_eq!(b.batch_host, vec![0, 0, 1]);
        assert_eq!(b.counts(), vec![2, 1]);
        assert_eq!(b.feat.size(), vec![3, 5]);
        assert!(PointBatch::from_parts(&pts, &grid, &[2, 2, 3], Device::Cpu).is_err(), "empty sample");
        assert!(PointBatch::from_parts(&pts, &grid, &[3, 2], Device::Cpu).is_err());
        assert!(PointBatch::from_parts(&pts, &grid, &[2], Device::Cpu).is_err());
        let e = PointBatch::from_parts(&pts, &[[0, 0, 0], [0, 0, 0], [1, 1, 1]], &[3], Device::Cpu).unwrap_err().to_string();
        assert!(e.contains("occurs twice"), "{e}");
        let mut bad = pts;
        bad[1][3] = f32::NAN;
        assert!(PointBatch::from_parts(&bad, &grid, &[2, 3], Device::Cpu).is_err());
    }
}
