//! The CenterPoint detector on a PTv3 backbone (spec A10 design):
//!
//!   points → PTv3 encoder (up-cast features at 0.05·2^L m) → BEV projection
//!   (Linear → BN → ReLU, scatter-max into the BEV canvas, Conv3×3 → BN → ReLU) → SECOND 2D backbone
//!   (strided stages, transposed-conv upsampling, concat) → shared conv → per task group a SeparateHead
//!   (heatmap, centre offset, z, log size, sin/cos yaw, velocity).
//!
//! or, with `model.encoder: {type: spunet}`, CenterPoint's own: points → mean-VFE voxels → sparse CNN
//! (`VoxelResBackBone8x`) → height compression (stride-8 BEV) → the same 2D backbone and head.
//!
//! The encoder lives under `encoder.*` with Pointcept's (PTv3) or OpenPCDet's (CNN) names, so a
//! pretrained `encoder.safetensors` loads into it directly; everything after it is under `bev.*`
//! (PTv3 only), `backbone.*`, `head.*`.
use crate::data::scan::{Point, POINT_FEATS};
use crate::det::config::{Backbone2dConfig, DetectorConfig, EncoderConfig, HeadConfig};
use crate::error::{Error, Result};
use crate::nn::layers::{BatchNorm1d, BatchNorm2d, Linear, WeightInit};
use crate::nn::ptv3::export::LoadReport;
use crate::nn::ptv3::{PointBatch, Ptv3};
use crate::nn::segment::{Clusters, Reduce};
use crate::nn::spunet::{SpUnet, SpUnetConfig};
use crate::util::rng::Rng;
use tch::nn;
use tch::{Kind, Tensor};

/// OpenPCDet's BN for the BEV layers (eps 1e-3, momentum 0.01).
fn bn2d(p: nn::Path, c: i64) -> BatchNorm2d {
    BatchNorm2d::new(p, c, nn::BatchNormConfig { eps: 1e-3, momentum: 0.01, ..Default::default() })
}

fn conv3(p: nn::Path, c_in: i64, c_out: i64, stride: i64, padding: i64, bias: bool) -> nn::Conv2D {
    nn::conv2d(p, c_in, c_out, 3, nn::ConvConfig { stride, padding, bias, ..Default::default() })
}

/// Conv → BN → ReLU.
#[derive(Debug)]
pub struct ConvBnRelu {
    conv: nn::Conv2D,
    bn: BatchNorm2d,
}

impl ConvBnRelu {
    /// Conv3×3 (stride 1, padding 1, no bias) → BN (OpenPCDet's) → ReLU, under `p/conv`, `p/bn`.
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64) -> ConvBnRelu {
        ConvBnRelu { conv: conv3(p / "conv", c_in, c_out, 1, 1, false), bn: bn2d(p / "bn", c_out) }
    }

    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        Ok(self.bn.forward_t(&x.apply(&self.conv), train)?.relu())
    }
}

/// Scatter of the up-cast voxels onto the BEV canvas.
#[derive(Debug)]
pub struct BevProjection {
    proj: Linear,
    norm: BatchNorm1d,
    post: ConvBnRelu,
    /// Up-cast cells per BEV cell, range minimum in up-cast cells, canvas size.
    factor: i64,
    origin: [i64; 2],
    width: i64,
    height: i64,
}

impl BevProjection {
    pub fn new(p: &nn::Path, c_in: i64, cfg: &DetectorConfig) -> Result<Self> {
        let (cell, _) = cfg.upcast_cell()?;
        let g = cfg.grid();
        let c = cfg.bev_channels;
        Ok(BevProjection {
            proj: Linear::new(&(p / "proj"), c_in, c, false, WeightInit::TorchDefault)?,
            norm: BatchNorm1d::new(&(p / "norm"), c)?,
            post: ConvBnRelu { conv: conv3(p / "post_conv", c, c, 1, 1, false), bn: bn2d(p / "post_bn", c) },
            factor: cfg.bev_factor()?,
            origin: [(cfg.range[0] / cell).round() as i64, (cfg.range[1] / cell).round() as i64],
            width: g.width as i64,
            height: g.height as i64,
        })
    }

    /// `feat [N, C_in]`, `grid [N, 3]` up-cast cells (caller's frame), `batch [N]` → `[B, C, H, W]`.
    /// Voxels outside the BEV range are dropped; several voxels (different z) of one BEV cell are
    /// max-pooled, which is why the projection ends in a ReLU (the canvas is zero elsewhere).
    pub fn forward(&self, feat: &Tensor, grid: &Tensor, batch: &Tensor, batch_size: i64, train: bool) -> Result<Tensor> {
        let x = self.norm.forward(&self.proj.forward(feat), train)?.relu();
        let canvas = self.scatter(&x, grid, batch, batch_size)?;
        self.post.forward(&canvas, train)
    }

    /// Scatter-max of `x [N, C]` into the zero canvas `[B, C, H, W]`.
    pub fn scatter(&self, x: &Tensor, grid: &Tensor, batch: &Tensor, batch_size: i64) -> Result<Tensor> {
        let ix = (grid.select(1, 0) - self.origin[0]).f_floor_divide_scalar(self.factor)?;
        let iy = (grid.select(1, 1) - self.origin[1]).f_floor_divide_scalar(self.factor)?;
        let inside = ix.ge(0).logical_and(&ix.lt(self.width)).logical_and(&iy.ge(0)).logical_and(&iy.lt(self.height));
        let keep = inside.nonzero().squeeze_dim(1);
        let c = x.size()[1];
        let cells = self.width * self.height;
        let mut canvas = Tensor::f_zeros([batch_size * cells, c], (x.kind(), x.device()))?;
        if keep.size()[0] > 0 {
            let key = batch.index_select(0, &keep) * cells + iy.index_select(0, &keep) * self.width + ix.index_select(0, &keep);
            let clusters = Clusters::from_keys(&key)?;
            let pooled = clusters.reduce(&x.index_select(0, &keep), Reduce::Max)?; // [M, C]
            canvas = canvas.f_index_copy(0, &clusters.keys, &pooled)?;
        }
        Ok(canvas.view([batch_size, self.height, self.width, c]).permute([0, 3, 1, 2]).contiguous())
    }
}

/// SECOND-style multi-scale 2D backbone (spec B4).
#[derive(Debug)]
pub struct Backbone2d {
    stages: Vec<Vec<ConvBnRelu>>,
    deblocks: Vec<(nn::ConvTranspose2D, BatchNorm2d)>,
}

impl Backbone2d {
    pub fn new(p: &nn::Path, c_in: i64, cfg: &Backbone2dConfig) -> Self {
        let mut stages = Vec::new();
        let mut deblocks = Vec::new();
        let mut c = c_in;
        for i in 0..cfg.layer_nums.len() {
            let f = cfg.num_filters[i];
            let q = p / format!("blocks{i}");
            // ZeroPad(1) + Conv3×3(stride s, padding 0) is Conv3×3(stride s, padding 1).
            let mut layers =
                vec![ConvBnRelu { conv: conv3(&q / "conv0", c, f, cfg.layer_strides[i], 1, false), bn: bn2d(&q / "bn0", f) }];
            for j in 0..cfg.layer_nums[i] {
                layers.push(ConvBnRelu {
                    conv: conv3(&q / format!("conv{}", j + 1), f, f, 1, 1, false),
                    bn: bn2d(&q / format!("bn{}", j + 1), f),
                });
            }
            stages.push(layers);
            let u = cfg.upsample_strides[i];
            let d = p / format!("deblocks{i}");
            let up = nn::conv_transpose2d(
                &d / "deconv",
                f,
                cfg.num_upsample_filters[i],
                u,
                nn::ConvTransposeConfig { stride: u, bias: false, ..Default::default() },
            );
            deblocks.push((up, bn2d(&d / "bn", cfg.num_upsample_filters[i])));
            c = f;
        }
        Backbone2d { stages, deblocks }
    }

    /// `[B, C_in, H, W]` → `[B, Σ num_upsample_filters, H, W]`.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut x = x.shallow_clone();
        let mut ups = Vec::new();
        for (layers, (up, bn)) in self.stages.iter().zip(&self.deblocks) {
            for l in layers {
                x = l.forward(&x, train)?;
            }
            ups.push(bn.forward_t(&x.apply(up), train)?.relu());
        }
        Ok(Tensor::cat(&ups, 1))
    }
}

/// One task group's outputs on the BEV grid.
#[derive(Debug)]
pub struct GroupOutput {
    /// `[B, n_classes, H, W]` heatmap logits.
    pub heatmap: Tensor,
    /// `[B, code, H, W]` regression in the target order [Δx, Δy, z, log l, log w, log h, sin, cos, (vx, vy)].
    pub regression: Tensor,
}

/// SeparateHead: per output a stack of `num_conv − 1` Conv3×3 → BN → ReLU and a final Conv3×3.
#[derive(Debug)]
struct Branch {
    hidden: Vec<ConvBnRelu>,
    out: nn::Conv2D,
}

impl Branch {
    fn new(p: &nn::Path, c_in: i64, c_mid: i64, c_out: i64, num_conv: usize, bias_init: Option<f64>) -> Branch {
        let kaiming = nn::Init::Kaiming {
            dist: nn::init::NormalOrUniform::Normal,
            fan: nn::init::FanInOut::FanIn,
            non_linearity: nn::init::NonLinearity::ReLU,
        };
        let mut hidden = Vec::new();
        let mut c = c_in;
        for i in 0..num_conv - 1 {
            hidden.push(ConvBnRelu {
                conv: nn::conv2d(
                    p / format!("conv{i}"),
                    c,
                    c_mid,
                    3,
                    nn::ConvConfig { padding: 1, ws_init: kaiming, ..Default::default() },
                ),
                bn: BatchNorm2d::new(p / format!("bn{i}"), c_mid, Default::default()),
            });
            c = c_mid;
        }
        let bs_init = nn::Init::Const(bias_init.unwrap_or(0.0));
        let ws_init = if bias_init.is_some() { nn::init::DEFAULT_KAIMING_UNIFORM } else { kaiming };
        let out = nn::conv2d(p / "out", c, c_out, 3, nn::ConvConfig { padding: 1, ws_init, bs_init, ..Default::default() });
        Branch { hidden, out }
    }
    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut h = x.shallow_clone();
        for l in &self.hidden {
            h = l.forward(&h, train)?;
        }
        Ok(h.apply(&self.out))
    }
}

#[derive(Debug)]
pub struct CenterHead {
    shared: ConvBnRelu,
    /// Per group: heatmap branch and the regression branches (center 2, center_z 1, dim 3, rot 2, vel 2).
    groups: Vec<(Branch, Vec<Branch>)>,
}

impl CenterHead {
    pub fn new(p: &nn::Path, c_in: i64, cfg: &HeadConfig) -> CenterHead {
        let shared = ConvBnRelu {
            conv: conv3(p / "shared_conv", c_in, cfg.share_conv, 1, 1, true),
            bn: BatchNorm2d::new(p / "shared_bn", cfg.share_conv, Default::default()),
        };
        let mut outs: Vec<(&str, i64)> = vec![("center", 2), ("center_z", 1), ("dim", 3), ("rot", 2)];
        if cfg.with_velocity {
            outs.push(("vel", 2));
        }
        let groups = cfg
            .groups
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let q = p / format!("task{i}");
                let hm = Branch::new(
                    &(&q / "hm"),
                    cfg.share_conv,
                    cfg.head_conv,
                    g.classes.len() as i64,
                    cfg.num_conv,
                    Some(cfg.init_bias),
                );
                let regs = outs
                    .iter()
                    .map(|(name, c)| Branch::new(&(&q / *name), cfg.share_conv, cfg.head_conv, *c, cfg.num_conv, None))
                    .collect();
                (hm, regs)
            })
            .collect();
        CenterHead { shared, groups }
    }

    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Vec<GroupOutput>> {
        let s = self.shared.forward(x, train)?;
        self.groups
            .iter()
            .map(|(hm, regs)| {
                Ok(GroupOutput {
                    heatmap: hm.forward(&s, train)?,
                    regression: Tensor::cat(&regs.iter().map(|b| b.forward(&s, train)).collect::<Result<Vec<_>>>()?, 1),
                })
            })
            .collect()
    }
}

/// The detector's 3D encoder.
#[derive(Debug)]
pub enum Encoder {
    Ptv3(Ptv3),
    Spunet(SpUnet),
}

/// The sparse CNN's input: mean-VFE voxels of a batch of scans.
#[derive(Debug)]
pub struct VoxelBatch {
    /// `[M, C]` float32 mean of each voxel's points `[x, y, z, intensity/255, Δt]`.
    pub feat: Tensor,
    /// `[M]` int64 sample index.
    pub batch: Tensor,
    /// `[M, 3]` int64 `(z, y, x)` voxel cells of the CNN's grid.
    pub zyx: Tensor,
    pub batch_size: i64,
}

impl VoxelBatch {
    /// Voxelize each scan's points with the CNN's grid and caps (OpenPCDet's order: per scan).
    pub fn from_scans<'a>(cfg: &SpUnetConfig, scans: impl Iterator<Item = &'a [Point]>, device: tch::Device) -> Result<Self> {
        let (mut feat, mut batch, mut zyx) = (Vec::<f32>::new(), Vec::<i64>::new(), Vec::<i64>::new());
        let mut b = 0i64;
        for points in scans {
            let flat: Vec<f32> = points.iter().flatten().copied().collect();
            let v = cfg.grid().voxelize(&flat, POINT_FEATS, cfg.max_points_per_voxel, cfg.max_voxels)?;
            for (f, c) in v.features.iter().zip(&v.coords) {
                feat.extend_from_slice(f);
                zyx.extend(c.iter().map(|&x| x as i64));
                batch.push(b);
            }
            b += 1;
        }
        let m = batch.len() as i64;
        if m == 0 {
            return Err(Error::data("voxel batch", "no point of the batch lies in model.encoder.point_cloud_range"));
        }
        Ok(VoxelBatch {
            feat: Tensor::from_slice(&feat).view([m, POINT_FEATS as i64]).to_device(device),
            batch: Tensor::from_slice(&batch).to_device(device),
            zyx: Tensor::from_slice(&zyx).view([m, 3]).to_device(device),
            batch_size: b,
        })
    }
}

/// A batch in its encoder's input form.
#[derive(Debug)]
pub enum DetBatch {
    /// Grid-sampled points (PTv3).
    Points(PointBatch),
    /// Voxels (the sparse CNN).
    Voxels(VoxelBatch),
}

impl DetBatch {
    pub fn batch_size(&self) -> i64 {
        match self {
            DetBatch::Points(p) => p.offsets.len() as i64,
            DetBatch::Voxels(v) => v.batch_size,
        }
    }
}

/// The whole detector.
#[derive(Debug)]
pub struct Detector {
    pub cfg: DetectorConfig,
    pub encoder: Encoder,
    /// The up-cast features' scatter onto the BEV canvas (PTv3); the CNN's height compression is
    /// its BEV map already.
    pub bev: Option<BevProjection>,
    pub backbone: Backbone2d,
    pub head: CenterHead,
}

/// What the detector returns for a batch.
#[derive(Debug)]
pub struct DetectorOutput {
    pub groups: Vec<GroupOutput>,
    /// Wall time of the encoder and of everything after it (seconds; CPU-synchronous timings).
    pub t_encoder: f64,
    pub t_bev_head: f64,
}

impl Detector {
    pub fn new(p: &nn::Path, cfg: &DetectorConfig) -> Result<Detector> {
        use crate::config::Validate;
        cfg.validate()?;
        let (encoder, bev, c_bev) = match &cfg.encoder {
            EncoderConfig::Ptv3(enc) => {
                let c_up = enc.upcast_channels().ok_or_else(|| Error::config("model.encoder.mode", "needs the up-cast mode"))?;
                let bev = BevProjection::new(&(p / "bev"), c_up, cfg)?;
                (Encoder::Ptv3(Ptv3::new(&(p / "encoder"), enc)?), Some(bev), cfg.bev_channels)
            }
            EncoderConfig::Spunet(cnn) => (Encoder::Spunet(SpUnet::new(&(p / "encoder"), cnn)?), None, cnn.bev_channels()),
        };
        let backbone = Backbone2d::new(&(p / "backbone"), c_bev, &cfg.backbone);
        let head = CenterHead::new(&(p / "head"), cfg.backbone.out_channels(), &cfg.head);
        Ok(Detector { cfg: cfg.clone(), encoder, bev, backbone, head })
    }

    /// `frozen_encoder`: run the encoder in eval mode without gradients (the probe protocol).
    pub fn forward(&self, batch: &DetBatch, rng: &mut Rng, train: bool, frozen_encoder: bool) -> Result<DetectorOutput> {
        let b = batch.batch_size();
        let t0 = crate::util::progress::timed("encoder");
        let encoded = if frozen_encoder {
            tch::no_grad(|| self.encode(batch, rng, false))?.detach()
        } else {
            self.encode(batch, rng, train)?
        };
        let t_encoder = t0.ms() / 1e3;
        let t1 = crate::util::progress::timed("bev_head");
        let canvas = match (encoded, &self.bev) {
            (Encoded::Upcast { feat, grid, batch }, Some(bev)) => {
                bev.forward(&feat.to_kind(Kind::Float), &grid, &batch, b, train)?
            }
            (Encoded::Bev(x), None) => x,
            _ => return Err(Error::runtime("encoder output and BEV stage disagree (built from different configs)")),
        };
        let x = self.backbone.forward(&canvas, train)?;
        let groups = self.head.forward(&x, train)?;
        Ok(DetectorOutput { groups, t_encoder, t_bev_head: t1.ms() / 1e3 })
    }

    /// The encoder's output: PTv3's up-cast voxels, or the CNN's height-compressed BEV map.
    fn encode(&self, batch: &DetBatch, rng: &mut Rng, train: bool) -> Result<Encoded> {
        match (&self.encoder, batch) {
            (Encoder::Ptv3(enc), DetBatch::Points(pb)) => {
                let up = enc
                    .forward(pb, rng, train)?
                    .upcast
                    .ok_or_else(|| Error::runtime("the encoder returned no up-cast features"))?;
                Ok(Encoded::Upcast { feat: up.feat, grid: up.grid, batch: up.batch })
            }
            (Encoder::Spunet(cnn), DetBatch::Voxels(v)) => {
                let out = cnn.forward(&v.feat, &v.batch, &v.zyx, train)?;
                Ok(Encoded::Bev(out.encoded.height_compression(v.batch_size)?)) // [B, C·D, H, W]
            }
            _ => Err(Error::runtime("the batch does not fit the encoder (points for PTv3, voxels for the sparse CNN)")),
        }
    }

    /// Load pretrained encoder weights: Pointcept names for PTv3, OpenPCDet names for the CNN
    /// (`vs` is the detector's store; the CNN's variables are found under `encoder.`).
    pub fn load_encoder(&self, vs: &nn::VarStore, path: &std::path::Path) -> Result<LoadReport> {
        match &self.encoder {
            Encoder::Ptv3(enc) => load_encoder(enc, path),
            Encoder::Spunet(_) => crate::nn::spunet::load_openpcdet_at(vs, "encoder.", path)?.complete(path),
        }
    }
}

/// What an encoder hands to the BEV stage.
#[derive(Debug)]
enum Encoded {
    /// `feat [N, C]` at up-cast cells `grid [N, 3]` of samples `batch [N]`.
    Upcast { feat: Tensor, grid: Tensor, batch: Tensor },
    /// `[B, C, H, W]`.
    Bev(Tensor),
}

impl Encoded {
    fn detach(self) -> Encoded {
        match self {
            Encoded::Upcast { feat, grid, batch } => Encoded::Upcast { feat: feat.detach(), grid, batch },
            Encoded::Bev(x) => Encoded::Bev(x.detach()),
        }
    }
}

/// Load a pretrained `encoder.safetensors` (Pointcept names) into `encoder`; every tensor the encoder
/// has must be in the file.
pub fn load_encoder(encoder: &Ptv3, path: &std::path::Path) -> Result<LoadReport> {
    encoder.load_pointcept(path)?.complete(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn bev_scatter_max_pools_into_the_right_cells() {
        let cfg = DetectorConfig::tiny(); // up-cast cell 0.2 m, BEV 0.8 m over ±51.2 m → 128 × 128
        let vs = nn::VarStore::new(Device::Cpu);
        let bev = BevProjection::new(&vs.root(), 3, &cfg).unwrap();
        // Up-cast cells: x cell 50 (10.0–10.2 m) → BEV (50 + 256) div 4 = 76; y cell −1 → 255 div 4 = 63.
        let grid = Tensor::from_slice2(&[[50i64, -1, 0], [51, -1, 3], [-300, 0, 0], [0, 0, 0]]);
        let batch = Tensor::from_slice(&[0i64, 0, 0, 1]);
        let x = Tensor::from_slice2(&[[1.0f32, 0.], [0., 2.], [5., 5.], [0.5, 0.25]]);
        let c = bev.scatter(&x, &grid, &batch, 2).unwrap();
        assert_eq!(c.size(), vec![2, 2, 128, 128]);
        let at = |b: i64, ch: i64, y: i64, xx: i64| c.double_value(&[b, ch, y, xx]);
        assert_eq!((at(0, 0, 63, 76), at(0, 1, 63, 76)), (1.0, 2.0), "two voxels of one cell are max-pooled");
        assert_eq!((at(1, 0, 64, 64), at(1, 1, 64, 64)), (0.5, 0.25), "sample 1 lands in its own canvas");
        assert_eq!(c.abs().sum(tch::Kind::Float).double_value(&[]), 3.75, "the out-of-range voxel is dropped");
        let full = bev.forward(&Tensor::ones([4, 3], (tch::Kind::Float, Device::Cpu)), &grid, &batch, 2, true).unwrap();
        assert_eq!(full.size(), vec![2, 64, 128, 128]);
    }

    /// The tiny CNN detector: 0.1 × 0.1 × 0.2 m voxels over [−51.2, 51.2]² × [−5, 3], 0.8 m BEV cells.
    fn cnn_config() -> DetectorConfig {
        let cnn = SpUnetConfig {
            voxel_size: [0.1, 0.1, 0.2],
            point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0],
            ..SpUnetConfig::default()
        };
        DetectorConfig { encoder: EncoderConfig::Spunet(cnn), ..DetectorConfig::tiny() }
    }

    /// Cells worked by hand: x = 0.05 → floor(51.25 / 0.1) = 512, z = 0.1 → floor(5.1 / 0.2) = 25; the
    /// corner point → (0, 1023, 0); x = 60 m is out of range.
    #[test]
    fn voxel_batch_holds_each_scans_mean_voxels_at_their_cells() {
        let EncoderConfig::Spunet(cnn) = cnn_config().encoder else { unreachable!() };
        let a: Vec<Point> = vec![[0.05, 0.05, 0.1, 0.5, 0.0], [0.07, 0.02, 0.15, 0.1, 0.0], [60.0, 0.0, 0.0, 1.0, 0.0]];
        let b: Vec<Point> = vec![[-51.15, 51.15, -4.9, 1.0, 0.05]];
        let v = VoxelBatch::from_scans(&cnn, [a.as_slice(), b.as_slice()].into_iter(), Device::Cpu).unwrap();
        assert_eq!(v.batch_size, 2);
        assert_eq!(Vec::<i64>::try_from(&v.batch).unwrap(), vec![0, 1]);
        assert_eq!(Vec::<i64>::try_from(&v.zyx.view([-1])).unwrap(), vec![25, 512, 512, 0, 1023, 0]);
        let f = Vec::<f32>::try_from(&v.feat.view([-1])).unwrap();
        let want = [0.06, 0.035, 0.125, 0.3, 0.0, -51.15, 51.15, -4.9, 1.0, 0.05];
        assert!(f.iter().zip(want).all(|(x, y)| (x - y).abs() < 1e-6), "{f:?}");
        let empty: Vec<Point> = vec![[90.0, 0.0, 0.0, 0.0, 0.0]];
        assert!(VoxelBatch::from_scans(&cnn, [empty.as_slice()].into_iter(), Device::Cpu).is_err());
    }

    /// One voxel at x = 10.0, y = −5.0 (cells 612, 462): the three stride-2 convs (k3, p1) take cell c to
    /// the outputs o with 2o − 1 ≤ c ≤ 2o + 1, so x 612 → 306 → 153 → {76, 77} and y 462 → 231 →
    /// {115, 116} → {57, 58}: the BEV map is non-zero only there, and the target grid puts the point in
    /// cell (57, 76) (floor(61.2 / 0.8), floor(46.2 / 0.8)).
    #[test]
    fn cnn_detector_places_voxels_in_their_bev_cell_and_the_probe_keeps_gradients_out() {
        tch::manual_seed(3);
        let cfg = cnn_config();
        let vs = nn::VarStore::new(Device::Cpu);
        let det = Detector::new(&vs.root(), &cfg).unwrap();
        assert!(det.bev.is_none());
        let EncoderConfig::Spunet(cnn) = &cfg.encoder else { unreachable!() };
        let pts: Vec<Point> = vec![[10.05, -4.95, 0.1, 0.5, 0.0]];
        let batch = DetBatch::Voxels(VoxelBatch::from_scans(cnn, [pts.as_slice()].into_iter(), Device::Cpu).unwrap());
        let Encoded::Bev(map) = det.encode(&batch, &mut Rng::new(0), false).unwrap() else { panic!() };
        assert_eq!(map.size(), vec![1, 256, 128, 128]);
        let active = map.abs().sum_dim_intlist([0, 1].as_slice(), false, Kind::Float).gt(0.0).nonzero();
        let cells: Vec<i64> = Vec::try_from(&active.reshape([-1])).unwrap();
        assert!(
            !cells.is_empty() && cells.chunks(2).all(|c| (57..=58).contains(&c[0]) && (76..=77).contains(&c[1])),
            "{cells:?}"
        );
        // The head's target for a car centred there peaks in the same cell.
        let car = crate::geom::boxes::Box3d::new([10.05, -4.95, 0.1], [4.0, 2.0, 1.5], 0.0);
        let label = crate::data::scan::BoxLabel::NuScenes(crate::data::classes::DetClass::Car);
        let h = &cfg.head;
        let t =
            crate::det::targets::assign(&[(car, label)], &h.groups, &cfg.grid(), h.gaussian_overlap, h.min_radius, h.max_objs);
        assert_eq!(t[0].index, vec![57 * 128 + 76]);

        let params = |prefix: &str| -> Vec<Tensor> {
            vs.variables().into_iter().filter(|(n, _)| n.starts_with(prefix)).map(|(_, t)| t).collect()
        };
        for frozen in [true, false] {
            for mut t in params("") {
                t.zero_grad();
            }
            let out = det.forward(&batch, &mut Rng::new(0), true, frozen).unwrap();
            assert_eq!(out.groups[0].heatmap.size(), vec![1, 1, 128, 128], "car group");
            out.groups.iter().map(|g| g.heatmap.sum(Kind::Float) + g.regression.sum(Kind::Float)).sum::<Tensor>().backward();
            let with_grad = |p: &str| {
                params(p)
                    .into_iter()
                    .filter(|t| t.grad().defined() && t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0)
                    .count()
            };
            assert!(with_grad("backbone.") > 0 && with_grad("head.") > 0);
            assert_eq!(with_grad("encoder.") == 0, frozen, "frozen = {frozen}");
        }
    }
}

#[cfg(test)]
mod batch_invariance {
    use super::*;
    use crate::nn::ptv3::procedural_scan::synthetic_scan;

    /// A scan's heatmaps do not depend on the scans batched with it (eval mode): what sharded
    /// validation and data-parallel training rely on. Scan A alone and after a larger scan B agree
    /// to float noise (kernels for batches of 1 and 2 round differently).
    #[test]
    fn a_scans_outputs_do_not_depend_on_its_batch_mates() {
        tch::manual_seed(5);
        let cfg = DetectorConfig::tiny();
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let det = Detector::new(&vs.root(), &cfg).unwrap();
        let mut rng = Rng::new(4);
        let a = synthetic_scan(&mut rng, 8, 500, 20.0);
        let b = synthetic_scan(&mut rng, 16, 900, 40.0);
        let batch = |scans: &[&crate::nn::ptv3::procedural_scan::SynthScan]| {
            let pb = crate::det::infer::batch_of(scans.iter().map(|s| (s.points.as_slice(), s.grid.as_slice())), tch::Device::Cpu).unwrap();
            DetBatch::Points(pb)
        };
        let alone = det.forward(&batch(&[&a]), &mut Rng::new(0), false, true).unwrap();
        let both = det.forward(&batch(&[&b, &a]), &mut Rng::new(0), false, true).unwrap();
        for (g1, g2) in alone.groups.iter().zip(&both.groups) {
            let d = (&g1.heatmap.get(0) - g2.heatmap.get(1)).abs().max().double_value(&[]);
            let r = (&g1.regression.get(0) - g2.regression.get(1)).abs().max().double_value(&[]);
            assert!(d < 1e-4 && r < 1e-4, "heatmap differs by {d}, regression by {r}");
        }
    }
}
