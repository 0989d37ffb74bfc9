//! CenterPoint's sparse CNN backbone, OpenPCDet's `VoxelResBackBone8x` (spec part B: B1 voxelization
//! with the mean VFE, B2 submanifold and strided sparse convolutions with residual blocks, B3 height
//! compression to BEV), built on our sparse conv operators. Variables carry OpenPCDet's
//! `state_dict` names and layouts (conv weights `[C_out, k0, k1, k2, C_in]` over `(z, y, x)`), so a
//! checkpoint loads by name; `tests/reference_fixtures.rs` reproduces OpenPCDet's own outputs.
//!
//! ```text
//! conv_input  SubM(C_in→16, k3) BN ReLU                              stride 1   [41, 1440, 1440]
//! conv1       2 × BasicBlock(16)                                     stride 1
//! conv2       SpConv(16→32, k3, s2, p1) BN ReLU, 2 × BasicBlock(32)  stride 2   [21, 720, 720]
//! conv3       SpConv(32→64, k3, s2, p1) BN ReLU, 2 × BasicBlock(64)  stride 4   [11, 360, 360]
//! conv4       SpConv(64→128, k3, s2, p(0,1,1)) BN ReLU, 2 × Basic    stride 8   [5, 180, 180]
//! conv_out    SpConv(128→128, k(3,1,1), s(2,1,1), p0) BN ReLU                   [2, 180, 180]
//! BasicBlock  y = ReLU(BN2(SubM2(ReLU(BN1(SubM1(x))))) + x), SubM k3 with bias
//! ```
//! BatchNorm1d eps 1e-3, momentum 0.01 (OpenPCDet's `norm_fn`).
pub mod voxelize;

use crate::config::Validate;
use crate::error::{Error, Result};
use crate::nn::kmap::{KernelMap, KmapBackend};
use crate::nn::layers::BatchNorm1d;
use crate::nn::spconv::{apply_kernel, kernel_from_spconv};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::{nn, Kind, Tensor};
pub use crate::nn::ptv3::export::LoadReport;
pub use voxelize::{VoxelGrid, Voxels};

/// The `type` key that marks a model config as the sparse CNN (an untagged one is PTv3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SpunetType {
    #[default]
    Spunet,
}

/// `type: spunet` model config: OpenPCDet's nuScenes CenterPoint voxel backbone by default
/// (`cbgs_voxel0075_res3d_centerpoint.yaml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpUnetConfig {
    #[serde(rename = "type")]
    pub kind: SpunetType,
    /// Point features fed to the mean VFE: nuScenes `[x, y, z, intensity, Δt]` = 5; Waymo 5 as well
    /// (`x, y, z, intensity, elongation`).
    pub in_channels: i64,
    /// Voxel edge (x, y, z), metres.
    pub voxel_size: [f32; 3],
    /// `[x_min, y_min, z_min, x_max, y_max, z_max]`, metres.
    pub point_cloud_range: [f32; 6],
    pub max_points_per_voxel: usize,
    pub max_voxels: usize,
    /// Widths of conv1..conv4 (OpenPCDet: 16, 32, 64, 128); conv_out keeps the last.
    pub channels: [i64; 4],
}

impl Default for SpUnetConfig {
    fn default() -> Self {
        SpUnetConfig {
            kind: SpunetType::Spunet,
            in_channels: 5,
            voxel_size: [0.075, 0.075, 0.2],
            point_cloud_range: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0],
            max_points_per_voxel: 10,
            max_voxels: 160_000,
            channels: [16, 32, 64, 128],
        }
    }
}

impl SpUnetConfig {
    /// OpenPCDet's Waymo CenterPoint voxel backbone (`centerpoint.yaml`: 0.1 × 0.1 × 0.15 m over
    /// [−75.2, 75.2] × [−75.2, 75.2] × [−2, 4], 5 points a voxel, 150,000 voxels).
    pub fn waymo() -> Self {
        SpUnetConfig {
            voxel_size: [0.1, 0.1, 0.15],
            point_cloud_range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0],
            max_points_per_voxel: 5,
            max_voxels: 150_000,
            ..Self::default()
        }
    }

    pub fn grid(&self) -> VoxelGrid {
        VoxelGrid { voxel_size: self.voxel_size, range: self.point_cloud_range }
    }

    /// BEV channels after height compression: `channels[3] × D_out`.
    pub fn bev_channels(&self) -> i64 {
        self.channels[3] * out_shape(&self.grid().sparse_shape()).0[0]
    }
}

impl Validate for SpUnetConfig {
    fn validate(&self) -> ghostpoint_core::Result<()> {
        let g = self.grid().grid_size();
        if self.in_channels < 3 {
            return Err(Error::config("in_channels", format!("{} must be ≥ 3 (x, y, z first)", self.in_channels)).into());
        }
        if self.voxel_size.iter().any(|&v| !(v > 0.0)) || g.iter().any(|&c| c < 1 || c > crate::nn::voxel::MAX_LOCAL_COORD) {
            return Err(Error::config(
                "voxel_size",
                format!("{:?} over the range gives a {g:?} grid; expected 1 to {} cells an axis", self.voxel_size, crate::nn::voxel::MAX_LOCAL_COORD),
            )
            .into());
        }
        if self.grid().sparse_shape()[0] < 25 {
            return Err(Error::config(
                "voxel_size",
                format!("{} z cells; conv2–conv4 and conv_out need at least 24 (conv_out's 3-high kernel needs 3 layers after conv4)", g[2]),
            )
            .into());
        }
        if self.channels.iter().any(|&c| c < 1) || self.max_points_per_voxel == 0 || self.max_voxels == 0 {
            return Err(Error::config("channels", "channels, max_points_per_voxel and max_voxels must be ≥ 1").into());
        }
        Ok(())
    }
}

/// Spatial shapes `(D, H, W)` after conv2, conv3, conv4 and conv_out, from conv1's; returns the
/// encoded shape and the three strided ones: `out = (in + 2p − k) / s + 1`.
fn out_shape(s1: &[i64; 3]) -> ([i64; 3], [[i64; 3]; 3]) {
    let f = |s: [i64; 3], k: [i64; 3], st: [i64; 3], p: [i64; 3]| [0, 1, 2].map(|a| (s[a] + 2 * p[a] - k[a]) / st[a] + 1);
    let s2 = f(*s1, [3; 3], [2; 3], [1; 3]);
    let s3 = f(s2, [3; 3], [2; 3], [1; 3]);
    let s4 = f(s3, [3; 3], [2; 3], [0, 1, 1]);
    (f(s4, [3, 1, 1], [2, 1, 1], [0; 3]), [s2, s3, s4])
}

/// A sparse feature map: rows `feat [M, C]` at `(batch, z, y, x)` cells of a `shape` grid.
#[derive(Debug)]
pub struct SparseTensor {
    pub feat: Tensor,
    /// `[M]` int64.
    pub batch: Tensor,
    /// `[M, 3]` int64 `(z, y, x)`.
    pub grid: Tensor,
    pub shape: [i64; 3],
}

impl SparseTensor {
    /// CenterPoint's height compression (spec B3): the dense `[B, C, D, H, W]` grid viewed as
    /// `[B, C·D, H, W]`, BEV channel `c·D + d`.
    pub fn height_compression(&self, batch_size: i64) -> Result<Tensor> {
        let (_, c) = self.feat.size2()?;
        let [d, h, w] = self.shape;
        let flat = self
            .batch
            .f_mul_scalar(d * h * w)?
            .f_add(&self.grid.f_select(1, 0)?.f_mul_scalar(h * w)?)?
            .f_add(&self.grid.f_select(1, 1)?.f_mul_scalar(w)?)?
            .f_add(&self.grid.f_select(1, 2)?)?;
        let dense = Tensor::f_zeros([batch_size * d * h * w, c], (self.feat.kind(), self.feat.device()))?
            .f_index_put(&[Some(flat)], &self.feat, false)?; // [B·D·H·W, C]
        Ok(dense.f_view([batch_size, d, h, w, c])?.f_permute([0, 4, 1, 2, 3])?.f_reshape([batch_size, c * d, h, w])?)
    }
}

/// A sparse conv weight in spconv's layout under `name.weight` (+ `name.bias`).
#[derive(Debug)]
pub struct Conv {
    /// `[C_out, k0, k1, k2, C_in]`.
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Conv {
    fn new(p: &nn::Path, c_in: i64, c_out: i64, k: [i64; 3], bias: bool) -> Result<Conv> {
        // spconv's reset_parameters: kaiming-uniform(a = √5) over fan_in = C_in·k0·k1·k2.
        let b = 1.0 / ((c_in * k.iter().product::<i64>()) as f64).sqrt();
        let init = nn::Init::Uniform { lo: -b, up: b };
        Ok(Conv {
            weight: p.f_var("weight", &[c_out, k[0], k[1], k[2], c_in], init)?,
            bias: if bias { Some(p.f_var("bias", &[c_out], init)?) } else { None },
        })
    }

    fn forward(&self, x: &Tensor, map: &KernelMap) -> Result<Tensor> {
        apply_kernel(x, &kernel_from_spconv(&self.weight)?, self.bias.as_ref(), map)
    }
}

/// conv → BN → ReLU (`name.0`, `name.1`).
#[derive(Debug)]
pub struct ConvBnRelu {
    pub conv: Conv,
    pub bn: BatchNorm1d,
}

impl ConvBnRelu {
    fn new(p: &nn::Path, c_in: i64, c_out: i64, k: [i64; 3]) -> Result<Self> {
        Ok(ConvBnRelu { conv: Conv::new(&(p / "0"), c_in, c_out, k, false)?, bn: BatchNorm1d::new(&(p / "1"), c_out)? })
    }
    fn forward(&self, x: &Tensor, map: &KernelMap, train: bool) -> Result<Tensor> {
        Ok(self.bn.forward(&self.conv.forward(x, map)?, train)?.f_relu()?)
    }
}

/// OpenPCDet's `SparseBasicBlock`: `conv1`, `bn1`, `conv2`, `bn2`, identity shortcut.
#[derive(Debug)]
pub struct BasicBlock {
    pub conv1: Conv,
    pub bn1: BatchNorm1d,
    pub conv2: Conv,
    pub bn2: BatchNorm1d,
}

impl BasicBlock {
    fn new(p: &nn::Path, c: i64) -> Result<Self> {
        Ok(BasicBlock {
            conv1: Conv::new(&(p / "conv1"), c, c, [3; 3], true)?,
            bn1: BatchNorm1d::new(&(p / "bn1"), c)?,
            conv2: Conv::new(&(p / "conv2"), c, c, [3; 3], true)?,
            bn2: BatchNorm1d::new(&(p / "bn2"), c)?,
        })
    }
    fn forward(&self, x: &Tensor, map: &KernelMap, train: bool) -> Result<Tensor> {
        let y = self.bn1.forward(&self.conv1.forward(x, map)?, train)?.f_relu()?;
        let y = self.bn2.forward(&self.conv2.forward(&y, map)?, train)?;
        Ok((y + x).f_relu()?)
    }
}

/// A strided sparse conv → BN → ReLU with its geometry.
#[derive(Debug)]
pub struct Down {
    pub layer: ConvBnRelu,
    pub kernel: [usize; 3],
    pub stride: [i64; 3],
    pub padding: [i64; 3],
}

impl Down {
    fn new(p: &nn::Path, c_in: i64, c_out: i64, kernel: [usize; 3], stride: [i64; 3], padding: [i64; 3]) -> Result<Self> {
        let k = kernel.map(|v| v as i64);
        Ok(Down { layer: ConvBnRelu::new(p, c_in, c_out, k)?, kernel, stride, padding })
    }

    /// The output grid's shape for input shape `shape`: `(in + 2p − k) / s + 1` per axis.
    pub fn out_shape(&self, shape: [i64; 3]) -> [i64; 3] {
        [0, 1, 2].map(|a| (shape[a] + 2 * self.padding[a] - self.kernel[a] as i64) / self.stride[a] + 1)
    }

    /// `x` at `(batch, grid)` of a `shape` grid → the strided tensor.
    fn forward(&self, x: &Tensor, batch: &Tensor, grid: &Tensor, shape: [i64; 3], train: bool) -> Result<SparseTensor> {
        let (map, ob, og) = KernelMap::strided_axes(batch, grid, self.kernel, self.stride, self.padding, Some(shape))?;
        Ok(SparseTensor { feat: self.layer.forward(x, &map, train)?, batch: ob, grid: og, shape: self.out_shape(shape) })
    }
}

/// A stage: an optional strided entry conv, then residual blocks on its submanifold map.
#[derive(Debug)]
pub struct Stage {
    pub down: Option<Down>,
    pub blocks: Vec<BasicBlock>,
}

#[derive(Debug)]
pub struct SpUnet {
    pub cfg: SpUnetConfig,
    pub conv_input: ConvBnRelu,
    /// conv1 … conv4.
    pub stages: Vec<Stage>,
    pub conv_out: Down,
    backend: KmapBackend,
}

/// Every scale CenterPoint keeps (`multi_scale_3d_features`) and the encoded tensor.
#[derive(Debug)]
pub struct SpUnetOutput {
    /// `x_conv1` … `x_conv4`.
    pub x_conv: Vec<SparseTensor>,
    pub encoded: SparseTensor,
}

impl SpUnet {
    /// Build under `p` with OpenPCDet's module names (`conv_input.0.weight`, `conv2.0.1.running_mean`,
    /// `conv3.1.conv1.bias`, …).
    pub fn new(p: &nn::Path, cfg: &SpUnetConfig) -> Result<Self> {
        cfg.validate()?;
        let c = cfg.channels;
        let conv_input = ConvBnRelu::new(&(p / "conv_input"), cfg.in_channels, c[0], [3; 3])?;
        let mut stages = Vec::new();
        for s in 0..4 {
            let ps = p / format!("conv{}", s + 1);
            let (down, first) = if s == 0 {
                (None, 0)
            } else {
                let pad = if s == 3 { [0, 1, 1] } else { [1, 1, 1] };
                (Some(Down::new(&(&ps / "0"), c[s - 1], c[s], [3; 3], [2; 3], pad)?), 1)
            };
            let blocks = (0..2).map(|i| BasicBlock::new(&(&ps / (first + i)), c[s])).collect::<Result<Vec<_>>>()?;
            stages.push(Stage { down, blocks });
        }
        let conv_out = Down::new(&(p / "conv_out"), c[3], c[3], [3, 1, 1], [2, 1, 1], [0; 3])?;
        Ok(SpUnet { cfg: cfg.clone(), conv_input, stages, conv_out, backend: KmapBackend::Auto })
    }

    /// `feat [M, C_in]` voxel features at `(batch [M], zyx [M, 3])` (int64) cells of the config's
    /// grid → every scale and the encoded tensor.
    pub fn forward(&self, feat: &Tensor, batch: &Tensor, zyx: &Tensor, train: bool) -> Result<SpUnetOutput> {
        let (_, c) = feat.size2()?;
        if c != self.cfg.in_channels {
            return Err(Error::data("voxels", format!("{c} feature channels, the backbone expects {}", self.cfg.in_channels)));
        }
        let shape = self.cfg.grid().sparse_shape();
        let subm = KernelMap::submanifold(batch, zyx, 3, self.backend)?;
        let mut x = SparseTensor {
            feat: self.conv_input.forward(feat, &subm, train)?,
            batch: batch.shallow_clone(),
            grid: zyx.shallow_clone(),
            shape,
        };
        let mut subm = Some(subm);
        let mut x_conv = Vec::with_capacity(4);
        for st in &self.stages {
            if let Some(down) = &st.down {
                x = down.forward(&x.feat, &x.batch, &x.grid, x.shape, train)?;
                subm = None;
            }
            let map = match subm.take() {
                Some(m) => m,
                None => KernelMap::submanifold(&x.batch, &x.grid, 3, self.backend)?,
            };
            for blk in &st.blocks {
                x.feat = blk.forward(&x.feat, &map, train)?;
            }
            x_conv.push(SparseTensor { feat: x.feat.shallow_clone(), batch: x.batch.shallow_clone(), grid: x.grid.shallow_clone(), shape: x.shape });
        }
        let encoded = self.conv_out.forward(&x.feat, &x.batch, &x.grid, x.shape, train)?;
        Ok(SpUnetOutput { x_conv, encoded })
    }
}

/// Load an OpenPCDet-named safetensors file into `vs` (names equal; `num_batches_tracked` counters
/// ignored). A shape mismatch is an error naming the entry.
pub fn load_openpcdet(vs: &nn::VarStore, path: &Path) -> Result<LoadReport> {
    load_openpcdet_at(vs, "", path)
}

/// The variables of `vs` under `prefix` (e.g. `encoder.` in the detector), names without it.
fn vars_at(vs: &nn::VarStore, prefix: &str) -> Vec<(String, Tensor)> {
    let mut vars: Vec<(String, Tensor)> =
        vs.variables().into_iter().filter_map(|(n, t)| n.strip_prefix(prefix).map(|m| (m.to_string(), t))).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// [`load_openpcdet`] into the variables of `vs` under `prefix` (the file's names carry no prefix).
pub fn load_openpcdet_at(vs: &nn::VarStore, prefix: &str, path: &Path) -> Result<LoadReport> {
    let file = Tensor::read_safetensors(path).map_err(|e| Error::data(path, e.to_string()))?;
    let mut by_name: std::collections::HashMap<String, Tensor> = file.into_iter().collect();
    let mut missing = Vec::new();
    tch::no_grad(|| -> Result<()> {
        for (name, mut var) in vars_at(vs, prefix) {
            let Some(src) = by_name.remove(&name) else {
                missing.push(name);
                continue;
            };
            if src.size() != var.size() {
                return Err(Error::data(path, format!("{name}: shape {:?} in the file, model has {:?}", src.size(), var.size())));
            }
            var.f_copy_(&src.f_to_kind(var.kind())?.f_to_device(var.device())?)?;
        }
        Ok(())
    })?;
    let mut unexpected: Vec<String> = by_name.into_keys().filter(|n| !n.ends_with(".num_batches_tracked")).collect();
    unexpected.sort();
    Ok(LoadReport { missing, unexpected })
}

/// Write `vs` as an OpenPCDet-named safetensors file, with a zero `num_batches_tracked` beside every
/// BatchNorm (OpenPCDet's momentum is fixed, so PyTorch never reads it), atomically.
pub fn save_openpcdet(vs: &nn::VarStore, path: &Path) -> Result<()> {
    save_openpcdet_at(vs, "", path)
}

/// [`save_openpcdet`] of the variables under `prefix`, written without it.
pub fn save_openpcdet_at(vs: &nn::VarStore, prefix: &str, path: &Path) -> Result<()> {
    let mut vars: Vec<(String, Tensor)> = vars_at(vs, prefix).into_iter().map(|(n, t)| (n, t.detach().to_device(tch::Device::Cpu))).collect();
    let counters: Vec<String> =
        vars.iter().filter_map(|(n, _)| n.strip_suffix(".running_mean")).map(|p| format!("{p}.num_batches_tracked")).collect();
    for c in counters {
        vars.push((c, Tensor::zeros([], (Kind::Int64, tch::Device::Cpu))));
    }
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let tmp = path.with_extension("safetensors.tmp");
    Tensor::write_safetensors(&vars, &tmp)?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Whether a model config file selects the sparse CNN (`type: spunet` at its top level).
pub fn is_spunet_file(path: &Path) -> Result<bool> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let v: serde_yaml::Value = serde_yaml::from_str(&text).map_err(|e| Error::config(path.display().to_string(), format!("invalid YAML: {e}")))?;
    Ok(v.get("type").and_then(|t| t.as_str()) == Some("spunet"))
}

/// `ghostpoint model` for the CNN: parameters per top-level module and the total.
pub fn param_table(cfg: &SpUnetConfig) -> Result<String> {
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let _m = SpUnet::new(&vs.root(), cfg)?;
    let rows = param_counts(&vs);
    let mut out = format!("{:<24} {:>12}\n", "module", "parameters");
    for (m, n) in &rows {
        out += &format!("{m:<24} {n:>12}\n");
    }
    out += &format!("{:<24} {:>12}\n", "total", rows.iter().map(|r| r.1).sum::<i64>());
    Ok(out)
}

/// Parameters per top-level module (`conv_input`, `conv1` … `conv_out`), in build order.
pub fn param_counts(vs: &nn::VarStore) -> Vec<(String, i64)> {
    let mut counts: Vec<(String, i64)> =
        ["conv_input", "conv1", "conv2", "conv3", "conv4", "conv_out"].iter().map(|m| (m.to_string(), 0)).collect();
    for (name, t) in vs.variables() {
        let top = name.split('.').next().unwrap_or_default();
        match counts.iter_mut().find(|(m, _)| m == top) {
            Some(e) if t.requires_grad() => e.1 += t.numel() as i64,
            _ => {}
        }
    }
    counts
}

#[cfg(test)]
mod tests;
