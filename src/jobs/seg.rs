//! The segmentation job's config (`configs/seg/*.yaml`; `ghostpoint probe | finetune --task semseg`):
//! the PTv3 encoder, the head, the loss, the crop given to the encoder, nuScenes training and
//! validation data with lidarseg labels, augmentations and the schedule.
use crate::config::{check_range, Validate};
use crate::data::loader::LoaderConfig;
use crate::data::source::DataSource;
use crate::data::transforms::Augment;
use crate::error::{Error, Result};
use crate::nn::ptv3::Ptv3Config;
use crate::seg::head::SegHeadConfig;
use crate::seg::loss::SegLossConfig;
use crate::train::kit::{segmentation_optim, OptimConfig};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SegConfig {
    pub seed: u64,
    /// auto | cpu | cuda:N
    pub device: String,
    /// libtorch intra-op threads (0 = default).
    pub threads: i32,
    /// The PTv3 encoder, in the encoder-only mode with up-casting (the probe reads its up-cast level).
    pub encoder: Ptv3Config,
    pub head: SegHeadConfig,
    pub loss: SegLossConfig,
    /// `[x0, y0, z0, x1, y1, z1]` (m, LiDAR frame): the points given to the encoder. Points outside
    /// are still predicted, with the label of the nearest point inside.
    pub range: [f64; 6],
    /// Training keyframes: a nuScenes tree with lidarseg labels (`point_labels: true`).
    pub train: DataSource,
    /// Validation keyframes, predicted in the devkit's submission layout and scored with `eval lidarseg`.
    pub val: Option<DataSource>,
    pub loader: LoaderConfig,
    /// Training augmentations (validation only crops to `range`).
    pub augments: Vec<Augment>,
    /// Pointcept's nuScenes semseg schedule ([`OptimConfig::segmentation`]); keys not given come from it.
    #[serde(deserialize_with = "segmentation_optim")]
    pub optim: OptimConfig,
    /// Fraction of training keyframes with labels: max(1, round(f·N)), chosen with the seed.
    pub label_fraction: f64,
    /// Save a checkpoint every N steps (0 = only at the end).
    pub checkpoint_every: u64,
    /// The offset branch and the instance grouping (`--task panoptic` only).
    pub panoptic: PanopticHeadConfig,
    /// Data parallelism, when launched as ranks (`torchrun`; `train::dist`).
    pub dist: crate::train::dist::DistConfig,
}

crate::train::dist::data_parallel_config!(SegConfig);

/// Panoptic segmentation on top of the semantic head: an offset branch trained with L1 to each thing
/// point's instance centre (the mean of the instance's points in the scan), and at prediction time
/// the thing points' predicted centres grouped per class as connected components of their `k`
/// nearest neighbours within `radius` (our pseudo-instance BFS; the references use mean-shift or
/// BFS on the shifted points [assumed]).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PanopticHeadConfig {
    pub offset_weight: f64,
    pub radius: f64,
    pub k: usize,
}

impl Default for PanopticHeadConfig {
    fn default() -> Self {
        PanopticHeadConfig { offset_weight: 1.0, radius: 0.5, k: 16 }
    }
}

impl Default for SegConfig {
    fn default() -> Self {
        let r = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0];
        SegConfig {
            seed: 0,
            device: "auto".into(),
            threads: 0,
            encoder: Ptv3Config::default(),
            head: SegHeadConfig::Linear,
            loss: SegLossConfig::default(),
            range: r,
            train: DataSource::Nuscenes(Default::default()),
            val: None,
            loader: LoaderConfig { batch_size: 2, ..Default::default() },
            augments: vec![
                Augment::Flip { p: 0.5 },
                Augment::RotateZ { max_angle: std::f64::consts::PI, p: 1.0 },
                Augment::Scale { min: 0.9, max: 1.1 },
                Augment::RangeFilter { min: [r[0], r[1], r[2]], max: [r[3], r[4], r[5]] },
            ],
            optim: OptimConfig::segmentation(),
            label_fraction: 1.0,
            checkpoint_every: 500,
            panoptic: PanopticHeadConfig::default(),
            dist: Default::default(),
        }
    }
}

impl SegConfig {
    /// The up-cast channels and the stem's, checked against the encoder's mode.
    pub fn channels(&self) -> Result<(i64, i64)> {
        let up = self.encoder.upcast_channels().ok_or_else(|| {
            Error::config("encoder.mode", "segmentation probes need `mode: {type: encoder-only, up_cast_level: N}`")
        })?;
        Ok((up, self.encoder.enc_channels[0]))
    }
}

impl Validate for SegConfig {
    fn validate(&self) -> ghostpoint_core::Result<()> {
        let check = || -> Result<()> {
            self.encoder.validate_at("encoder")?;
            self.channels()?;
            if let SegHeadConfig::Decoder { hidden } = self.head {
                if hidden < 1 {
                    return Err(Error::config("head.hidden", format!("{hidden} must be ≥ 1")));
                }
            }
            let r = self.range;
            if !(r.iter().all(|v| v.is_finite()) && r[0] < r[3] && r[1] < r[4] && r[2] < r[5]) {
                return Err(Error::config("range", format!("{r:?} is not [x0, y0, z0, x1, y1, z1] with x0 < x1, y0 < y1, z0 < z1")));
            }
            self.loader.validate("loader")?;
            for (i, a) in self.augments.iter().enumerate() {
                a.validate(&format!("augments[{i}]"))?;
            }
            self.optim.validate("optim")?;
            self.dist.validate()?;
            check_range("label_fraction", self.label_fraction, 0.0, 1.0, false, true)?;
            check_range("panoptic.offset_weight", self.panoptic.offset_weight, 0.0, 1e3, true, true)?;
            check_range("panoptic.radius", self.panoptic.radius, 0.0, 10.0, false, true)?;
            if self.panoptic.k == 0 {
                return Err(Error::config("panoptic.k", "must be ≥ 1"));
            }
            for (key, src) in [("train", Some(&self.train)), ("val", self.val.as_ref())] {
                match src {
                    None => {}
                    Some(DataSource::Nuscenes(v)) if v.point_labels => {}
                    Some(DataSource::Nuscenes(_)) => {
                        return Err(Error::config(format!("{key}.point_labels"), "must be true: the probe trains and scores on lidarseg labels"))
                    }
                    Some(_) => return Err(Error::config(key, "segmentation needs a nuScenes tree with lidarseg labels")),
                }
            }
            crate::util::device::parse_device(&self.device).map(|_| ())
        };
        check().map_err(Into::into)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Keys a config leaves out come from Pointcept's semseg schedule, not the pretraining preset;
    /// the shipped configs parse and validate.
    #[test]
    fn optim_defaults_and_shipped_configs() {
        let c: SegConfig = serde_yaml::from_str("optim: {max_steps: 5}").unwrap();
        assert_eq!((c.optim.lr, c.optim.warmup, c.optim.adamw.weight_decay, c.optim.max_steps), (2e-3, 0.04, 5e-3, Some(5)));
        for f in ["configs/seg/tiny.yaml", "configs/evidence/seg.yaml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(f);
            let c: SegConfig = crate::config::load(Some(&path), &[]).unwrap();
            c.validate().unwrap();
            assert_eq!(c.channels().unwrap(), (64 + 128 + 256, 16), "{f}");
        }
        let bad: SegConfig = serde_yaml::from_str("encoder: {mode: {type: encoder-decoder}}").unwrap();
        assert!(bad.validate().unwrap_err().to_string().contains("encoder.mode"));
        let bad: SegConfig = serde_yaml::from_str("train: {type: nuscenes, point_labels: false}").unwrap();
        assert!(bad.validate().unwrap_err().to_string().contains("train.point_labels"));
    }
}
