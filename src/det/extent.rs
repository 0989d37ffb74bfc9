//! The extent probe (issue 13, docs/EVIDENCE.md): does a frozen encoder know where objects extend,
//! also where the LiDAR saw nothing?
//!
//!   points → frozen PTv3 (up-cast features) → BEV projection (Linear → BN → ReLU, scatter-max,
//!   Conv3×3 → BN → ReLU) → `hidden_convs` × (Conv3×3 → BN → ReLU) → Conv3×3 → one logit per class
//!
//! The head is the same for every encoder and small, with a fixed receptive field of
//! `2 · (hidden_convs + 2) + 1` cells (9 cells = 3.6 m at the default 0.4 m and two hidden convs):
//! an empty cell can only be scored from what the features of observed voxels within that field
//! encode. Targets: a cell is inside a class's box when its centre lies in the BEV footprint of a
//! labelled box of that class (boxes with at least one LiDAR return, as the detector's targets; the
//! footprint reading is the default of docs/EVIDENCE.md's open decision). Every cell also records
//! whether an input point fell in it, so AP is reported on cells with and without returns.
use crate::data::scan::{BoxLabel, Point};
use crate::det::config::DetectorConfig;
use crate::det::model::{BevProjection, ConvBnRelu};
use crate::det::targets::{BevGrid, Label};
use crate::error::{Error, Result};
use crate::eval::binned_ap::{average_precision, ScoreBins};
use crate::geom::boxes::Box3d;
use serde::{Deserialize, Serialize};
use tch::nn;
use tch::Tensor;

/// The probe head (`extent:` in a detection config; only `probe --task extent` reads it).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ExtentConfig {
    /// BEV cell (metres), a multiple of the encoder's up-cast cell.
    pub cell: f64,
    /// Channels of the projection and of the hidden convs.
    pub channels: i64,
    /// Conv3×3 → BN → ReLU layers between the projection's conv and the output conv.
    pub hidden_convs: usize,
}

impl Default for ExtentConfig {
    fn default() -> Self {
        ExtentConfig { cell: 0.4, channels: 32, hidden_convs: 2 }
    }
}

impl ExtentConfig {
    /// The probe's grid over the detector's range.
    pub fn grid(&self, det: &DetectorConfig) -> BevGrid {
        det.with_bev(self.cell, self.channels).grid()
    }

    /// Receptive field of the head in cells (side of the square).
    pub fn receptive_field(&self) -> usize {
        2 * (self.hidden_convs + 2) + 1
    }

    pub fn validate(&self, det: &DetectorConfig) -> Result<()> {
        let (cell, _) = det.upcast_cell()?;
        let f = self.cell / cell;
        if !(f >= 1.0 && (f - f.round()).abs() < 1e-6) {
            return Err(Error::config(
                "extent.cell",
                format!("must be a multiple of the up-cast cell {cell} m, got {}", self.cell),
            ));
        }
        if self.channels < 1 {
            return Err(Error::config("extent.channels", "must be at least 1"));
        }
        Ok(())
    }
}

/// One sample's targets on the probe grid (row-major `y · W + x`).
#[derive(Debug, Clone, PartialEq)]
pub struct ExtentTargets {
    /// `[K, H, W]`: 1 where the cell centre is inside a box of class k.
    pub inside: Vec<u8>,
    /// `[H, W]`: 1 where at least one input point falls.
    pub occupied: Vec<u8>,
}

/// Rasterize the BEV footprints of `boxes` per class of `classes` (cell centres inside, bounds
/// inclusive); boxes of other classes are ignored.
pub fn rasterize(boxes: &[(Box3d, BoxLabel)], classes: &[Label], grid: &BevGrid) -> Vec<u8> {
    let (w, h) = (grid.width, grid.height);
    let mut out = vec![0u8; classes.len() * w * h];
    for (b, label) in boxes {
        let Some(k) = classes.iter().position(|c| c.0 == *label) else { continue };
        let corners = b.bev_corners();
        let lo = |i: usize| corners.iter().map(|c| c[i]).fold(f64::INFINITY, f64::min);
        let hi = |i: usize| corners.iter().map(|c| c[i]).fold(f64::NEG_INFINITY, f64::max);
        // Cells whose centre min + (i + ½)·cell can lie in [lo, hi].
        let span = |lo: f64, hi: f64, origin: f64, n: usize| {
            let a = ((lo - origin) / grid.cell - 0.5).ceil().max(0.0) as usize;
            let b = ((hi - origin) / grid.cell - 0.5).floor();
            (a, if b < 0.0 { None } else { Some((b as usize).min(n - 1)) })
        };
        let ((x0, x1), (y0, y1)) = (span(lo(0), hi(0), grid.min[0], w), span(lo(1), hi(1), grid.min[1], h));
        let (Some(x1), Some(y1)) = (x1, y1) else { continue };
        let (s, c) = b.yaw.sin_cos();
        for y in y0..=y1 {
            let cy = grid.min[1] + (y as f64 + 0.5) * grid.cell - b.center[1];
            for x in x0..=x1 {
                let cx = grid.min[0] + (x as f64 + 0.5) * grid.cell - b.center[0];
                let (lx, ly) = (c * cx + s * cy, -s * cx + c * cy);
                if lx.abs() <= 0.5 * b.size[0] && ly.abs() <= 0.5 * b.size[1] {
                    out[(k * h + y) * w + x] = 1;
                }
            }
        }
    }
    out
}

/// Cells holding at least one of `points` (x, y in the grid's frame; points outside are ignored).
pub fn occupancy(points: &[Point], grid: &BevGrid) -> Vec<u8> {
    let mut out = vec![0u8; grid.width * grid.height];
    for p in points {
        let x = ((p[0] as f64 - grid.min[0]) / grid.cell).floor();
        let y = ((p[1] as f64 - grid.min[1]) / grid.cell).floor();
        if x >= 0.0 && y >= 0.0 && (x as usize) < grid.width && (y as usize) < grid.height {
            out[y as usize * grid.width + x as usize] = 1;
        }
    }
    out
}

/// The probe head on the frozen encoder's up-cast features.
#[derive(Debug)]
pub struct ExtentHead {
    bev: BevProjection,
    hidden: Vec<ConvBnRelu>,
    out: nn::Conv2D,
}

impl ExtentHead {
    pub fn new(p: &nn::Path, c_in: i64, det: &DetectorConfig, cfg: &ExtentConfig, classes: usize) -> Result<ExtentHead> {
        cfg.validate(det)?;
        let c = cfg.channels;
        let bev = BevProjection::new(&(p / "bev"), c_in, &det.with_bev(cfg.cell, c))?;
        let hidden = (0..cfg.hidden_convs).map(|i| ConvBnRelu::new(&(p / format!("hidden{i}")), c, c)).collect();
        // RetinaNet's prior init (π = 0.01, bias −log((1 − π)/π)): a cell is rarely inside a box.
        let bs_init = nn::Init::Const(-(99.0f64).ln());
        let out = nn::conv2d(p / "out", c, classes as i64, 3, nn::ConvConfig { padding: 1, bs_init, ..Default::default() });
        Ok(ExtentHead { bev, hidden, out })
    }

    /// Up-cast `feat [N, C]`, `grid [N, 3]`, `batch [N]` → logits `[B, K, H, W]`.
    pub fn forward(&self, feat: &Tensor, grid: &Tensor, batch: &Tensor, batch_size: i64, train: bool) -> Result<Tensor> {
        let mut x = self.bev.forward(feat, grid, batch, batch_size, train)?;
        for l in &self.hidden {
            x = l.forward(&x, train)?;
        }
        Ok(x.apply(&self.out))
    }
}

/// Per-sample score histograms of a validation pass: `counts[s][k][r][t][b]` = cells of sample `s`,
/// class `k`, with returns (`r` = 1) or without (0), inside a box (`t` = 1) or not, whose logit
/// falls in bin `b`. Every (cell, class) of every sample is counted once.
#[derive(Debug, Clone, PartialEq)]
pub struct ExtentHistograms {
    pub samples: Vec<String>,
    pub classes: Vec<String>,
    pub bins: ScoreBins,
    /// The probe's cell (metres).
    pub cell: f64,
    pub counts: Vec<u32>,
}

/// Which cells an AP is over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellSet {
    WithReturns,
    WithoutReturns,
    All,
}

impl ExtentHistograms {
    pub fn new(classes: Vec<String>, bins: ScoreBins, cell: f64) -> ExtentHistograms {
        ExtentHistograms { samples: Vec::new(), classes, bins, cell, counts: Vec::new() }
    }

    fn per_sample(&self) -> usize {
        self.classes.len() * 4 * self.bins.n
    }

    /// Add one sample: `logits [K, H, W]` flattened, with its targets.
    pub fn add_sample(&mut self, id: &str, logits: &[f32], t: &ExtentTargets) {
        let (k, n, hw) = (self.classes.len(), self.bins.n, t.occupied.len());
        assert_eq!((logits.len(), t.inside.len()), (k * hw, k * hw), "logits / targets do not match the grid");
        let mut h = vec![0u32; self.per_sample()];
        for c in 0..k {
            for i in 0..hw {
                let (r, pos) = (t.occupied[i] as usize, t.inside[c * hw + i] as usize);
                h[((c * 2 + r) * 2 + pos) * n + self.bins.bin(logits[c * hw + i] as f64)] += 1;
            }
        }
        self.samples.push(id.to_string());
        self.counts.extend(h);
    }

    /// The histogram counts of sample `s` (what [`Self::add_sample`] added for it).
    pub fn sample_counts(&self, s: usize) -> &[u32] {
        let n = self.per_sample();
        &self.counts[s * n..(s + 1) * n]
    }

    /// Append a sample's counts made by another pass (a rank's share of a sharded validation).
    pub fn push_counts(&mut self, id: &str, counts: &[u32]) -> Result<()> {
        if counts.len() != self.per_sample() {
            return Err(Error::runtime(format!(
                "sample {id}: {} histogram counts, this probe's classes and bins make {}",
                counts.len(),
                self.per_sample()
            )));
        }
        self.samples.push(id.to_string());
        self.counts.extend_from_slice(counts);
        Ok(())
    }

    /// AP of class `k` (None: the mean over classes with positives) on `set`, with sample `i`
    /// weighted `weights[i]` (None: all 1). None when no class has a positive cell there.
    pub fn ap(&self, k: Option<usize>, set: CellSet, weights: Option<&[f64]>) -> Option<f64> {
        let Some(k) = k else {
            let v: Vec<f64> = (0..self.classes.len()).filter_map(|k| self.ap(Some(k), set, weights)).collect();
            return (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        };
        let n = self.bins.n;
        let (mut pos, mut neg) = (vec![0.0; n], vec![0.0; n]);
        let rs: &[usize] = match set {
            CellSet::WithReturns => &[1],
            CellSet::WithoutReturns => &[0],
            CellSet::All => &[0, 1],
        };
        for s in 0..self.samples.len() {
            let w = weights.map_or(1.0, |w| w[s]);
            if w == 0.0 {
                continue;
            }
            let base = s * self.per_sample();
            for &r in rs {
                let at = |t: usize| base + ((k * 2 + r) * 2 + t) * n;
                for b in 0..n {
                    neg[b] += w * self.counts[at(0) + b] as f64;
                    pos[b] += w * self.counts[at(1) + b] as f64;
                }
            }
        }
        average_precision(&pos, &neg)
    }

    /// [`Self::ap`] of class `class` (None: the headline mean over classes with positives) on `set`
    /// for every resample of `weights` (`[R][S]`): one GEMM of the weights with the per-sample
    /// histograms, then AP per row.
    pub fn ap_resampled(&self, class: Option<usize>, set: CellSet, weights: &[Vec<f64>]) -> Result<Vec<Option<f64>>> {
        let (s, k, n) = (self.samples.len() as i64, self.classes.len(), self.bins.n);
        if weights.is_empty() || s == 0 {
            return Ok(vec![None; weights.len()]);
        }
        let counts: Vec<f64> = self.counts.iter().map(|&c| c as f64).collect();
        let h = Tensor::from_slice(&counts).view([s, k as i64, 2, 2, n as i64]);
        let h = match set {
            CellSet::WithReturns => h.select(2, 1),
            CellSet::WithoutReturns => h.select(2, 0),
            CellSet::All => h.sum_dim_intlist([2i64].as_slice(), false, tch::Kind::Double),
        }; // [S, K, 2 (neg, pos), n]
        let flat: Vec<f64> = weights.iter().flatten().copied().collect();
        let w = Tensor::from_slice(&flat).view([weights.len() as i64, s]);
        let sums =
            Vec::<f64>::try_from(w.matmul(&h.reshape([s, -1])).flatten(0, -1)).map_err(|e| Error::runtime(e.to_string()))?;
        let row = 2 * n * k;
        Ok((0..weights.len())
            .map(|r| {
                let aps: Vec<f64> = (0..k)
                    .filter(|&c| class.is_none_or(|x| x == c))
                    .filter_map(|c| {
                        let o = r * row + c * 2 * n;
                        average_precision(&sums[o + n..o + 2 * n], &sums[o..o + n])
                    })
                    .collect();
                (!aps.is_empty()).then(|| aps.iter().sum::<f64>() / aps.len() as f64)
            })
            .collect())
    }

    /// Positive (cell, class) count of class `k` on `set`.
    pub fn positives(&self, k: usize, set: CellSet) -> u64 {
        let n = self.bins.n;
        let rs: &[usize] = match set {
            CellSet::WithReturns => &[1],
            CellSet::WithoutReturns => &[0],
            CellSet::All => &[0, 1],
        };
        (0..self.samples.len())
            .flat_map(|s| rs.iter().map(move |&r| s * self.per_sample() + ((k * 2 + r) * 2 + 1) * n))
            .map(|o| self.counts[o..o + n].iter().map(|&c| c as u64).sum::<u64>())
            .sum()
    }

    pub fn metrics(&self, weights: Option<&[f64]>) -> ExtentMetrics {
        let per_class = self
            .classes
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let m = ClassExtent {
                    ap_with_returns: self.ap(Some(k), CellSet::WithReturns, weights),
                    ap_without_returns: self.ap(Some(k), CellSet::WithoutReturns, weights),
                    ap_all: self.ap(Some(k), CellSet::All, weights),
                    positives_with_returns: self.positives(k, CellSet::WithReturns),
                    positives_without_returns: self.positives(k, CellSet::WithoutReturns),
                };
                (name.clone(), m)
            })
            .collect();
        ExtentMetrics {
            ap_with_returns: self.ap(None, CellSet::WithReturns, weights),
            ap_without_returns: self.ap(None, CellSet::WithoutReturns, weights),
            ap_all: self.ap(None, CellSet::All, weights),
            per_class,
            samples: self.samples.clone(),
            cell_m: self.cell,
            bins: [self.bins.lo, self.bins.hi, self.bins.n as f64],
            definition: DEFINITION.into(),
        }
    }

    /// `dir/extent_metrics.json` (the metrics, the sample ids, the bins) and
    /// `dir/extent_hist.safetensors` (`counts`, int32 `[S, K, 2, 2, bins]`).
    pub fn write(&self, dir: &std::path::Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let counts: Vec<i32> = self.counts.iter().map(|&c| c as i32).collect();
        let t =
            Tensor::from_slice(&counts).view([self.samples.len() as i64, self.classes.len() as i64, 2, 2, self.bins.n as i64]);
        let path = dir.join("extent_hist.safetensors");
        let tmp = dir.join(".extent_hist.safetensors.tmp");
        Tensor::write_safetensors(&[("counts", &t)], &tmp).map_err(|e| Error::data(&tmp, e.to_string()))?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
        crate::util::files::write_json_atomic(dir.join("extent_metrics.json"), &self.metrics(None))?;
        Ok(())
    }

    /// Read what [`ExtentHistograms::write`] wrote.
    pub fn read(dir: &std::path::Path) -> Result<ExtentHistograms> {
        let m: ExtentMetrics = crate::util::files::read_json(dir.join("extent_metrics.json"))?;
        // The run writes it plain; the copy kept in the repository is gzipped.
        let plain = dir.join("extent_hist.safetensors");
        let path = if plain.exists() { plain } else { dir.join("extent_hist.safetensors.gz") };
        let bytes = crate::util::files::read_decompressed(&path)?;
        let file = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| Error::data(&path, e.to_string()))?;
        let t = file.tensor("counts").map_err(|_| Error::data(&path, "no `counts` tensor"))?;
        let classes: Vec<String> = m.per_class.iter().map(|(n, _)| n.clone()).collect();
        let bins = ScoreBins { lo: m.bins[0], hi: m.bins[1], n: m.bins[2] as usize };
        let want = vec![m.samples.len(), classes.len(), 2, 2, bins.n];
        if t.shape() != want.as_slice() || t.dtype() != safetensors::Dtype::I32 {
            return Err(Error::data(
                &path,
                format!("`counts` is {:?} {:?}, extent_metrics.json describes int32 {want:?}", t.dtype(), t.shape()),
            ));
        }
        let counts: Vec<i32> = t.data().chunks_exact(4).map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        Ok(ExtentHistograms {
            samples: m.samples,
            classes,
            bins,
            cell: m.cell_m,
            counts: counts.into_iter().map(|c| c as u32).collect(),
        })
    }
}

const DEFINITION: &str = "per BEV cell and class: positive when the cell centre lies in the footprint of a box of the class with at least one LiDAR return; AP (scikit-learn's average precision, logits binned, one threshold a bin) over the cells with at least one input point (with_returns), without one (without_returns) or all; the headline is the mean over classes with positives";

/// One class's extent APs (None: no positive cell in that set).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassExtent {
    pub ap_with_returns: Option<f64>,
    pub ap_without_returns: Option<f64>,
    pub ap_all: Option<f64>,
    pub positives_with_returns: u64,
    pub positives_without_returns: u64,
}

/// `eval/extent_metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtentMetrics {
    pub ap_with_returns: Option<f64>,
    pub ap_without_returns: Option<f64>,
    pub ap_all: Option<f64>,
    /// In the probe's class order.
    pub per_class: Vec<(String, ClassExtent)>,
    pub samples: Vec<String>,
    pub cell_m: f64,
    /// Logit bins: [lo, hi, count].
    pub bins: [f64; 3],
    pub definition: String,
}

impl ExtentMetrics {
    /// A short table for the terminal.
    pub fn render(&self) -> String {
        let f = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{x:.4}"));
        let mut s = format!(
            "extent AP on {} scans ({} m cells): with returns {}, without returns {}, all {}\nclass\twith\twithout\tpositives with/without\n",
            self.samples.len(),
            self.cell_m,
            f(self.ap_with_returns),
            f(self.ap_without_returns),
            f(self.ap_all)
        );
        for (name, c) in &self.per_class {
            s += &format!(
                "{name}\t{}\t{}\t{}/{}\n",
                f(c.ap_with_returns),
                f(c.ap_without_returns),
                c.positives_with_returns,
                c.positives_without_returns
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::classes::DetClass;

    fn grid() -> BevGrid {
        BevGrid { min: [-4.0, -4.0], cell: 0.4, width: 20, height: 20 }
    }

    #[test]
    fn an_axis_aligned_box_covers_the_cells_whose_centres_it_contains() {
        // A 2.0 × 1.3 m car at (0.1, 0.0): x ∈ [−0.9, 1.1], y ∈ [−0.65, 0.65]. Cell centres are
        // −4 + (i + ½)·0.4 = −3.8, −3.4, …: x centres −0.6, −0.2, 0.2, 0.6, 1.0 (i = 8…12, five),
        // y centres −0.6, −0.2, 0.2, 0.6 (j = 8…11, four): 20 cells, none on an edge.
        let car = Label(BoxLabel::NuScenes(DetClass::Car));
        let ped = Label(BoxLabel::NuScenes(DetClass::Pedestrian));
        let b = Box3d::new([0.1, 0.0, 0.0], [2.0, 1.3, 1.5], 0.0);
        let r = rasterize(&[(b, car.0)], &[ped, car], &grid());
        let cells: Vec<(usize, usize)> = (0..400).filter(|&i| r[400 + i] == 1).map(|i| (i % 20, i / 20)).collect();
        assert_eq!(r[..400].iter().map(|&v| v as usize).sum::<usize>(), 0, "no pedestrian cells");
        assert_eq!(cells.len(), 20);
        assert!(cells.iter().all(|&(x, y)| (8..=12).contains(&x) && (8..=11).contains(&y)), "{cells:?}");
    }

    #[test]
    fn a_rotated_box_follows_its_heading_and_the_grid_clips_it() {
        // A 2.1 × 1.2 m car at (0.1, 0) turned 90°: 1.2 m along x, 2.1 m along y. x ∈ [−0.5, 0.7]
        // → centres −0.2, 0.2, 0.6 (3); y ∈ [−1.05, 1.05] → −1.0, −0.6, −0.2, 0.2, 0.6, 1.0 (6): 18.
        let car = Label(BoxLabel::NuScenes(DetClass::Car));
        let b = Box3d::new([0.1, 0.0, 0.0], [2.1, 1.2, 1.5], std::f64::consts::FRAC_PI_2);
        let r = rasterize(&[(b, car.0)], &[car], &grid());
        assert_eq!(r.iter().map(|&v| v as usize).sum::<usize>(), 18);
        // A box straddling the grid's corner keeps only the cells inside the grid.
        let corner = Box3d::new([-4.0, -4.0, 0.0], [1.7, 1.7, 1.0], 0.0);
        let r = rasterize(&[(corner, car.0)], &[car], &grid());
        // x, y ∈ [−4.85, −3.15]: centres −3.8, −3.4 (two each, inside the grid) → 4 cells.
        assert_eq!(r.iter().map(|&v| v as usize).sum::<usize>(), 4);
        assert_eq!((r[0], r[1], r[20], r[21], r[2]), (1, 1, 1, 1, 0));
    }

    #[test]
    fn occupancy_marks_cells_with_points() {
        let p = |x: f32, y: f32| -> Point { [x, y, 0.0, 0.0, 0.0] };
        let o = occupancy(&[p(-3.9, -3.9), p(-3.7, -3.8), p(0.0, 0.0), p(9.0, 0.0), p(-4.1, 0.0)], &grid());
        // (−3.9, −3.9) and (−3.7, −3.8) share cell (0, 0); (0, 0) is cell (10, 10); two are outside.
        assert_eq!(o.iter().map(|&v| v as usize).sum::<usize>(), 2);
        assert_eq!((o[0], o[10 * 20 + 10]), (1, 1));
    }

    #[test]
    fn the_head_maps_upcast_voxels_to_class_logits_on_its_grid() {
        let det = DetectorConfig::tiny(); // up-cast 0.2 m, range ±51.2 m
        let cfg = ExtentConfig::default();
        assert_eq!((cfg.grid(&det).width, cfg.grid(&det).height, cfg.receptive_field()), (256, 256, 9));
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let head = ExtentHead::new(&vs.root(), 3, &det, &cfg, 4).unwrap();
        let grid = Tensor::from_slice2(&[[0i64, 0, 0], [10, 10, 0]]);
        let out = head
            .forward(&Tensor::ones([2, 3], (tch::Kind::Float, tch::Device::Cpu)), &grid, &Tensor::from_slice(&[0i64, 1]), 2, true)
            .unwrap();
        assert_eq!(out.size(), vec![2, 4, 256, 256]);
        let bad = ExtentConfig { cell: 0.3, ..cfg };
        assert!(bad.validate(&det).unwrap_err().to_string().contains("extent.cell"));
    }

    #[test]
    fn histograms_count_every_cell_once_and_give_the_exact_ap_of_distinct_scores() {
        // Two classes on a 2 × 2 grid. Sample a: cells 0, 1 occupied; class 0 inside at cells 0, 2.
        let bins = ScoreBins { lo: -4.0, hi: 4.0, n: 80 };
        let mut h = ExtentHistograms::new(vec!["car".into(), "pedestrian".into()], bins, 0.4);
        let ta = ExtentTargets { inside: vec![1, 0, 1, 0, 0, 0, 0, 1], occupied: vec![1, 1, 0, 0] };
        // Class 0 logits: cell 0 (with returns, +) 3.0, cell 1 (with, −) 1.0, cell 2 (without, +) 0.5,
        // cell 3 (without, −) 2.0. Class 1: only cell 3 (without) is positive, scored lowest.
        h.add_sample("a", &[3.0, 1.0, 0.5, 2.0, 1.5, 1.2, 0.9, -1.0], &ta);
        let tb = ExtentTargets { inside: vec![0, 1, 0, 0, 0, 0, 0, 0], occupied: vec![0, 1, 0, 0] };
        h.add_sample("b", &[0.0, 2.5, -2.0, -3.0, 0.0, 0.0, 0.0, 0.0], &tb);
        assert_eq!(h.counts.iter().map(|&c| c as usize).sum::<usize>(), 2 * 2 * 4, "one count per (sample, class, cell)");
        // Class 0, with returns: a0 3.0 (+), b1 2.5 (+), a1 1.0 (−) → AP 1.
        assert_eq!(h.ap(Some(0), CellSet::WithReturns, None), Some(1.0));
        // Class 0, without returns: a3 2.0 (−), a2 0.5 (+), b0 0.0 (−), b2 −2 (−), b3 −3 (−) → P = 1/2 at R = 1.
        assert_eq!(h.ap(Some(0), CellSet::WithoutReturns, None), Some(0.5));
        // All cells: 3.0 +, 2.5 +, 2.0 −, 1.0 −, 0.5 + … → 1/3·1 + 1/3·1 + 1/3·3/5.
        assert!((h.ap(Some(0), CellSet::All, None).unwrap() - (2.0 + 0.6) / 3.0).abs() < 1e-12);
        // Class 1: no positive with returns (undefined); without returns: a2 0.9 (−), b0/b2/b3 0.0 (−),
        // a3 −1.0 (+): its one positive ranks last of 5 → 1/5.
        assert_eq!(h.ap(Some(1), CellSet::WithReturns, None), None);
        assert!((h.ap(Some(1), CellSet::WithoutReturns, None).unwrap() - 0.2).abs() < 1e-12);
        // Headline: the mean over classes with positives (class 0 only with returns).
        assert_eq!(h.ap(None, CellSet::WithReturns, None), Some(1.0));
        assert!((h.ap(None, CellSet::WithoutReturns, None).unwrap() - (0.5 + 0.2) / 2.0).abs() < 1e-12);
        // Weight 0 on sample b drops it: class 0 with returns is then a0 (+), a1 (−) → 1.
        assert_eq!(h.ap(Some(0), CellSet::WithReturns, Some(&[1.0, 0.0])), Some(1.0));
        assert_eq!((h.positives(0, CellSet::WithReturns), h.positives(0, CellSet::WithoutReturns)), (2, 1));
        // The batched resampling agrees with the one-at-a-time weighted AP.
        let ws = vec![vec![1.0, 1.0], vec![2.0, 0.0], vec![0.0, 2.0]];
        for set in [CellSet::WithReturns, CellSet::WithoutReturns, CellSet::All] {
            for class in [None, Some(0), Some(1)] {
                let batched = h.ap_resampled(class, set, &ws).unwrap();
                for (w, b) in ws.iter().zip(&batched) {
                    let one = h.ap(class, set, Some(w));
                    assert!(one.zip(*b).map_or(one == *b, |(x, y)| (x - y).abs() < 1e-12), "{set:?} {w:?}: {one:?} vs {b:?}");
                }
            }
        }
        // Written and read back unchanged.
        let dir = std::env::temp_dir().join(format!("gp-extent-{}", std::process::id()));
        h.write(&dir).unwrap();
        assert_eq!(ExtentHistograms::read(&dir).unwrap(), h);
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("extent_metrics.json")).unwrap()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!((m["ap_with_returns"].as_f64(), m["per_class"][1][1]["ap_with_returns"].is_null()), (Some(1.0), true));
    }
}
