//! The detector's configuration: every CenterPoint hyperparameter with its published default
//! (spec B4–B8, A10) and its OpenPCDet / CenterPoint name in the doc comment.
use crate::config::{check_positive, check_range, Validate};
use crate::det::targets::{nuscenes_groups, waymo_groups, BevGrid, TaskGroup, CODE_SIZE};
use crate::error::{Error, Result};
use crate::geom::nms::NmsConfig;
use crate::nn::ptv3::Ptv3Config;
use crate::nn::spunet::SpUnetConfig;
use serde::{Deserialize, Serialize};

/// `model.encoder`: PTv3 (an untagged map, as every config before the CNN) or CenterPoint's sparse
/// CNN (`type: spunet`, [`SpUnetConfig`]).
#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(untagged)]
pub enum EncoderConfig {
    Ptv3(Ptv3Config),
    Spunet(SpUnetConfig),
}

impl<'de> Deserialize<'de> for EncoderConfig {
    /// Dispatch on the `type` key (not serde's untagged matching, whose only error is "did not match
    /// any variant"): the chosen variant's own message and key path come through.
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error as _;
        let v = serde_yaml::Value::deserialize(d)?;
        let spunet = v.get("type").and_then(|t| t.as_str()) == Some("spunet");
        let typed = |e: serde_path_to_error::Error<serde_yaml::Error>| {
            let path = e.path().to_string();
            D::Error::custom(if path == "." { e.into_inner().to_string() } else { format!("{path}: {}", e.into_inner()) })
        };
        if spunet {
            serde_path_to_error::deserialize(v).map(EncoderConfig::Spunet).map_err(typed)
        } else {
            serde_path_to_error::deserialize(v).map(EncoderConfig::Ptv3).map_err(typed)
        }
    }
}

impl Default for EncoderConfig {
    fn default() -> Self {
        EncoderConfig::Ptv3(Ptv3Config::default())
    }
}

impl EncoderConfig {
    /// The PTv3 config, or an error naming `model.encoder.type` for `what` (a PTv3-only job).
    pub fn ptv3(&self, what: &str) -> Result<&Ptv3Config> {
        match self {
            EncoderConfig::Ptv3(c) => Ok(c),
            EncoderConfig::Spunet(_) => {
                Err(Error::config("model.encoder.type", format!("{what} needs a PTv3 encoder, not spunet")))
            }
        }
    }

    /// The grid-sampling cell of the PTv3 input (metres); None for the CNN, which voxelizes every
    /// point itself (CenterPoint feeds all points in range to its voxelization).
    pub fn grid_size(&self) -> Option<f64> {
        match self {
            EncoderConfig::Ptv3(c) => Some(c.grid_size),
            EncoderConfig::Spunet(_) => None,
        }
    }
}

/// SECOND-style 2D backbone (`BaseBEVBackbone`, spec B4).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Backbone2dConfig {
    /// `LAYER_NUMS`: 3×3 convs after each stage's strided conv.
    pub layer_nums: Vec<usize>,
    /// `LAYER_STRIDES`.
    pub layer_strides: Vec<i64>,
    /// `NUM_FILTERS`.
    pub num_filters: Vec<i64>,
    /// `UPSAMPLE_STRIDES` (transposed-conv strides back to the input resolution).
    pub upsample_strides: Vec<i64>,
    /// `NUM_UPSAMPLE_FILTERS`; the output has their sum as channels.
    pub num_upsample_filters: Vec<i64>,
}

impl Default for Backbone2dConfig {
    /// CenterPoint nuScenes / Waymo: [5, 5], [1, 2], [128, 256], [1, 2], [256, 256] → 512 channels.
    fn default() -> Self {
        Backbone2dConfig {
            layer_nums: vec![5, 5],
            layer_strides: vec![1, 2],
            num_filters: vec![128, 256],
            upsample_strides: vec![1, 2],
            num_upsample_filters: vec![256, 256],
        }
    }
}

impl Backbone2dConfig {
    pub fn out_channels(&self) -> i64 {
        self.num_upsample_filters.iter().sum()
    }
}

/// Post-processing NMS.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum NmsKind {
    /// Greedy rotated-BEV-IoU NMS per task group (OpenPCDet's default).
    Rotated(NmsConfig),
    /// CenterPoint's circle NMS with a squared-distance threshold per task group (`min_radius`).
    Circle { min_radius: Vec<f64>, post_max: usize },
    /// No NMS (top-K and the score threshold only).
    None,
}

/// Decoding (spec B8).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DecodeConfig {
    /// `MAX_OBJ_PER_SAMPLE`: top-K candidates per task group.
    pub top_k: usize,
    /// `SCORE_THRESH`.
    pub score_threshold: f64,
    /// `POST_CENTER_LIMIT_RANGE` [x_min, y_min, z_min, x_max, y_max, z_max].
    pub post_center_range: [f64; 6],
    /// CenterNet 3×3 max-pool peak extraction before top-K (available in OpenPCDet, off by default).
    pub max_pool_peaks: bool,
    pub nms: NmsKind,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            top_k: 500,
            score_threshold: 0.1,
            post_center_range: [-61.2, -61.2, -10.0, 61.2, 61.2, 10.0],
            max_pool_peaks: false,
            nms: NmsKind::Rotated(NmsConfig::default()),
        }
    }
}

/// The multi-group CenterHead (spec B5–B7).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct HeadConfig {
    /// `CLASS_NAMES_EACH_HEAD`.
    pub groups: Vec<TaskGroup>,
    /// `SHARED_CONV_CHANNEL`.
    pub share_conv: i64,
    /// `HEAD_CONV` channels of each SeparateHead branch.
    pub head_conv: i64,
    /// `NUM_HM_CONV` / `num_conv`: convolutions per branch including the final one.
    pub num_conv: usize,
    /// Predict velocity (nuScenes: yes; Waymo: no).
    pub with_velocity: bool,
    /// `GAUSSIAN_OVERLAP`.
    pub gaussian_overlap: f64,
    /// `MIN_RADIUS`.
    pub min_radius: i64,
    /// `NUM_MAX_OBJS` per sample and group.
    pub max_objs: usize,
    /// Heatmap bias init (`INIT_BIAS` −2.19: prior ≈ 0.1).
    pub init_bias: f64,
    /// `cls_weight`.
    pub cls_weight: f64,
    /// `loc_weight` (nuScenes 0.25, Waymo 2.0).
    pub loc_weight: f64,
    /// `code_weights` in our target order [Δx, Δy, z, log l, log w, log h, sin, cos, vx, vy]. CenterPoint
    /// (the original) puts the 0.2 on velocity; OpenPCDet's port ends up with it on the rotation.
    pub code_weights: Vec<f64>,
}

impl Default for HeadConfig {
    fn default() -> Self {
        HeadConfig {
            groups: nuscenes_groups(),
            share_conv: 64,
            head_conv: 64,
            num_conv: 2,
            with_velocity: true,
            gaussian_overlap: 0.1,
            min_radius: 2,
            max_objs: 500,
            init_bias: -2.19,
            cls_weight: 1.0,
            loc_weight: 0.25,
            code_weights: vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2],
        }
    }
}

impl HeadConfig {
    /// Regression channels: 10 with velocity, 8 without.
    pub fn code_size(&self) -> usize {
        if self.with_velocity {
            CODE_SIZE
        } else {
            CODE_SIZE - 2
        }
    }
    /// Waymo's head: one group, no velocity, loc weight 2, all code weights 1 (spec B5, B7).
    pub fn waymo() -> HeadConfig {
        HeadConfig {
            groups: waymo_groups(),
            with_velocity: false,
            min_radius: 1,
            loc_weight: 2.0,
            code_weights: vec![1.0; 8],
            ..Default::default()
        }
    }
}

/// PTv3 backbone → BEV projection → SECOND 2D backbone → CenterHead, or (`encoder: {type: spunet}`)
/// CenterPoint's own: sparse CNN → height compression → SECOND 2D backbone → CenterHead.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// The 3D encoder: PTv3 encoder-only with up-cast (the pretrained backbone's config), or the
    /// sparse CNN, whose stride-8 output grid is the BEV grid (`range` and `bev_cell` must match it).
    pub encoder: EncoderConfig,
    /// Point-cloud range [x_min, y_min, z_min, x_max, y_max, z_max] (nuScenes 0.1 setting).
    pub range: [f64; 6],
    /// BEV cell (metres): a multiple of the up-cast cell 0.05·2^L. The spec's A10 design uses 0.4 m.
    pub bev_cell: f64,
    /// Channels of the BEV projection `Linear → BN → ReLU` and its scatter-max canvas (A10: 128).
    pub bev_channels: i64,
    pub backbone: Backbone2dConfig,
    pub head: HeadConfig,
    pub decode: DecodeConfig,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig {
            encoder: EncoderConfig::default(),
            range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0],
            bev_cell: 0.4,
            bev_channels: 128,
            backbone: Backbone2dConfig::default(),
            head: HeadConfig::default(),
            decode: DecodeConfig::default(),
        }
    }
}

impl DetectorConfig {
    /// Up-cast cell (metres) and level (PTv3 only).
    pub fn upcast_cell(&self) -> Result<(f64, usize)> {
        let enc = self.encoder.ptv3("the BEV projection")?;
        let level = enc
            .upcast_target_level()
            .ok_or_else(|| Error::config("model.encoder.mode", "the detector needs the encoder-only mode with up-cast"))?;
        Ok((enc.grid_size * (1u64 << level) as f64, level))
    }

    /// Up-cast cells per BEV cell.
    pub fn bev_factor(&self) -> Result<i64> {
        let (cell, _) = self.upcast_cell()?;
        Ok((self.bev_cell / cell).round() as i64)
    }

    /// The head's BEV grid.
    pub fn grid(&self) -> BevGrid {
        let w = ((self.range[3] - self.range[0]) / self.bev_cell).round() as usize;
        let h = ((self.range[4] - self.range[1]) / self.bev_cell).round() as usize;
        BevGrid { min: [self.range[0], self.range[1]], cell: self.bev_cell, width: w, height: h }
    }

    /// The same detector with another BEV cell and projection width (the extent probe's grid).
    pub fn with_bev(&self, cell: f64, channels: i64) -> DetectorConfig {
        DetectorConfig { bev_cell: cell, bev_channels: channels, ..self.clone() }
    }

    /// The CNN's output grid is the head's: its stride-8 cells over its own range (CenterPoint's
    /// `feature_map_stride` 8 over `POINT_CLOUD_RANGE`).
    fn check_cnn_grid(&self, cnn: &SpUnetConfig) -> Result<()> {
        cnn.validate().map_err(|e| Error::config("model.encoder", e.to_string()))?;
        let stride_cell = [0, 1].map(|a| cnn.voxel_size[a] as f64 * CNN_BEV_STRIDE);
        if (stride_cell[0] - stride_cell[1]).abs() > 1e-6 || (self.bev_cell - stride_cell[0]).abs() > 1e-6 {
            return Err(Error::config(
                "model.bev_cell",
                format!(
                    "{} m, but the sparse CNN's BEV cells are {CNN_BEV_STRIDE} × voxel_size = {:.4} × {:.4} m (set bev_cell to it; x and y voxels must be equal)",
                    self.bev_cell, stride_cell[0], stride_cell[1]
                ),
            ));
        }
        for a in 0..6 {
            if (self.range[a] - cnn.point_cloud_range[a] as f64).abs() > 1e-4 {
                return Err(Error::config(
                    format!("model.range[{a}]"),
                    format!(
                        "{} differs from model.encoder.point_cloud_range[{a}] = {}: the CNN's grid is the BEV grid",
                        self.range[a], cnn.point_cloud_range[a]
                    ),
                ));
            }
        }
        let g = cnn.grid().grid_size();
        if g[0] % CNN_BEV_STRIDE as i64 != 0 || g[1] % CNN_BEV_STRIDE as i64 != 0 {
            return Err(Error::config(
                "model.encoder.voxel_size",
                format!("a {}×{} voxel grid is not divisible by the CNN's stride {CNN_BEV_STRIDE}", g[0], g[1]),
            ));
        }
        Ok(())
    }

    /// A small CPU configuration (tests, demos, the synthetic-world figures): tiny PTv3, 0.8 m BEV
    /// cells, a [2, 2] × [64, 128] 2D backbone.
    pub fn tiny() -> DetectorConfig {
        DetectorConfig {
            encoder: EncoderConfig::Ptv3(
                Ptv3Config::tiny().with_mode(crate::nn::ptv3::config::Ptv3Mode::EncoderOnly { up_cast_level: 2 }),
            ),
            bev_cell: 0.8,
            bev_channels: 64,
            backbone: Backbone2dConfig {
                layer_nums: vec![2, 2],
                layer_strides: vec![1, 2],
                num_filters: vec![64, 128],
                upsample_strides: vec![1, 2],
                num_upsample_filters: vec![64, 64],
            },
            head: HeadConfig { share_conv: 64, head_conv: 64, ..Default::default() },
            ..Default::default()
        }
    }
}

/// The sparse CNN's x/y stride at its output (conv2–conv4 each halve the grid).
pub const CNN_BEV_STRIDE: f64 = 8.0;

fn multiple_of(v: f64, unit: f64) -> bool {
    let r = v / unit;
    (r - r.round()).abs() < 1e-6 && r.round() >= 1.0
}

impl Validate for DetectorConfig {
    fn validate(&self) -> ghostpoint_core::Result<()> {
        // The checks return this crate's error; the trait takes the core one.
        let check = || -> Result<()> {
            check_positive("model.bev_cell", self.bev_cell)?;
            let cell = match &self.encoder {
                EncoderConfig::Ptv3(enc) => {
                    enc.validate_at("model.encoder")?;
                    let (cell, _) = self.upcast_cell()?;
                    if !multiple_of(self.bev_cell, cell) {
                        return Err(Error::config(
                            "model.bev_cell",
                            format!("{} m is not a whole multiple of the encoder's up-cast cell {cell} m", self.bev_cell),
                        ));
                    }
                    cell
                }
                EncoderConfig::Spunet(cnn) => {
                    self.check_cnn_grid(cnn)?;
                    self.bev_cell
                }
            };
            for a in 0..3 {
                if !(self.range[a] < self.range[a + 3]) {
                    return Err(Error::config(format!("model.range[{a}]"), "minimum must be below the maximum"));
                }
            }
            for a in 0..2 {
                if !multiple_of(self.range[a + 3] - self.range[a], self.bev_cell)
                    || !multiple_of(self.range[a].abs().max(cell), cell)
                {
                    return Err(Error::config(
                        format!("model.range[{a}]"),
                        format!("the x/y extent and minimum must be multiples of bev_cell {} m", self.bev_cell),
                    ));
                }
            }
            let b = &self.backbone;
            let n = b.layer_nums.len();
            if n == 0
                || b.layer_strides.len() != n
                || b.num_filters.len() != n
                || b.upsample_strides.len() != n
                || b.num_upsample_filters.len() != n
            {
                return Err(Error::config(
                    "model.backbone",
                    "layer_nums, layer_strides, num_filters, upsample_strides and num_upsample_filters need one entry per stage",
                ));
            }
            let mut total = 1;
            for (i, (&s, &u)) in b.layer_strides.iter().zip(&b.upsample_strides).enumerate() {
                total *= s;
                if s < 1 || u != total {
                    return Err(Error::config(
                        format!("model.backbone.upsample_strides[{i}]"),
                        format!(
                            "{u}: must equal the cumulative layer stride {total} so every scale returns to the BEV resolution"
                        ),
                    ));
                }
            }
            let g = self.grid();
            if g.width % total as usize != 0 || g.height % total as usize != 0 {
                return Err(Error::config(
                    "model.backbone.layer_strides",
                    format!("the BEV grid {}×{} is not divisible by the total stride {total}", g.width, g.height),
                ));
            }
            let h = &self.head;
            if h.groups.is_empty() || h.groups.iter().any(|g| g.classes.is_empty()) {
                return Err(Error::config("model.head.groups", "needs at least one group, each with at least one class"));
            }
            if h.code_weights.len() != h.code_size() {
                return Err(Error::config(
                    "model.head.code_weights",
                    format!(
                        "{} weights for a code size of {} (with_velocity: {})",
                        h.code_weights.len(),
                        h.code_size(),
                        h.with_velocity
                    ),
                ));
            }
            if h.num_conv == 0 {
                return Err(Error::config("model.head.num_conv", "must be at least 1"));
            }
            check_range("model.head.gaussian_overlap", h.gaussian_overlap, 0.0, 1.0, false, false)?;
            check_range("model.decode.score_threshold", self.decode.score_threshold, 0.0, 1.0, true, false)?;
            if let NmsKind::Circle { min_radius, .. } = &self.decode.nms {
                if min_radius.len() != h.groups.len() {
                    return Err(Error::config(
                        "model.decode.nms.min_radius",
                        format!("{} radii for {} task groups", min_radius.len(), h.groups.len()),
                    ));
                }
            }
            Ok(())
        };
        check().map_err(Into::into)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::spunet::SpUnetConfig;

    fn parse(yaml: &str) -> Result<DetectorConfig> {
        let v: serde_yaml::Value = serde_yaml::from_str(yaml).unwrap();
        let c: DetectorConfig = crate::config::from_value(v, "test")?;
        c.validate()?;
        Ok(c)
    }

    /// A CNN detector over the tiny grid: 0.1 m voxels over ±51.2 m, stride 8 → 0.8 m BEV cells.
    const CNN: &str = "encoder: {type: spunet, voxel_size: [0.1, 0.1, 0.2], point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]}\nbev_cell: 0.8\n";

    #[test]
    fn untagged_encoder_is_ptv3_and_type_spunet_the_cnn() {
        let ptv3 = parse("encoder: {enc_depths: [1, 1, 1, 1, 1]}\n").unwrap();
        assert!(matches!(&ptv3.encoder, EncoderConfig::Ptv3(c) if c.enc_depths == vec![1; 5]));
        let cnn = parse(CNN).unwrap();
        let EncoderConfig::Spunet(c) = &cnn.encoder else { panic!("{:?}", cnn.encoder) };
        assert_eq!((c.voxel_size, c.channels, c.max_points_per_voxel), ([0.1, 0.1, 0.2], [16, 32, 64, 128], 10));
        assert_eq!(cnn.grid().width, 128, "102.4 m / 0.8 m");
        // What a run writes as config.yaml reads back the same (the tag survives serialization).
        let back = parse(&serde_yaml::to_string(&cnn).unwrap()).unwrap();
        assert_eq!(back, cnn);
        let text = serde_yaml::to_string(&DetectorConfig::tiny()).unwrap();
        assert!(!text.contains("type: spunet"));
        assert_eq!(parse(&text).unwrap(), DetectorConfig::tiny());
    }

    #[test]
    fn a_cnn_whose_grid_is_not_the_bev_grid_is_refused_naming_the_key() {
        // A typo inside the CNN's map names it (not serde's "did not match any variant").
        let e = parse("encoder: {type: spunet, voxel_szie: [0.1, 0.1, 0.2]}\n").unwrap_err().to_string();
        assert!(e.contains("voxel_szie") && e.contains("encoder"), "{e}");
        let e = parse(&CNN.replace("bev_cell: 0.8", "bev_cell: 0.4")).unwrap_err().to_string();
        assert!(e.contains("model.bev_cell") && e.contains("0.8000"), "{e}");
        let e = parse(&format!("{CNN}range: [-50.4, -51.2, -5.0, 50.4, 51.2, 3.0]\n")).unwrap_err().to_string();
        assert!(e.contains("model.range[0]") && e.contains("-51.2"), "{e}");
        let e = parse(&CNN.replace("[0.1, 0.1, 0.2]", "[0.1, 0.2, 0.2]")).unwrap_err().to_string();
        assert!(e.contains("model.bev_cell") && e.contains("x and y"), "{e}");
        // 0.3 m voxels do not divide the 102.4 m range (341.3 cells): refused.
        let e = parse(&CNN.replace("[0.1, 0.1, 0.2]", "[0.3, 0.3, 0.2]").replace("bev_cell: 0.8", "bev_cell: 2.4")).unwrap_err();
        assert!(e.to_string().contains("model."), "{e}");
        // PTv3-only stages name the encoder type.
        let cnn = parse(CNN).unwrap();
        let e = cnn.encoder.ptv3("probe --task extent").unwrap_err().to_string();
        assert!(e.contains("model.encoder.type") && e.contains("probe --task extent"), "{e}");
        assert!(cnn.upcast_cell().is_err());
        assert_eq!(SpUnetConfig::default().bev_channels(), 256, "128 channels × 2 z cells (CenterPoint's 256)");
    }
}
