//! The detection job's config (`configs/detect/*.yaml`, `ghostpoint probe | finetune`): the detector,
//! its training and validation data, augmentations, GT sampling, CBGS and CenterPoint's schedule; and
//! reading a finished run back ([`load_detector`], for `predict`).
use crate::config::{check_range, Validate};
use crate::data::loader::LoaderConfig;
use crate::data::source::DataSource;
use crate::data::transforms::Augment;
use crate::det::config::DetectorConfig;
use crate::det::model::Detector;
use crate::det::train_set::GtSamplingConfig;
use crate::error::{Error, Result};
use crate::train::ckpt;
use crate::train::kit::{detection_optim, OptimConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::nn::VarStore;
use tch::Device;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Frozen encoder, detector trained from scratch after it.
    Probe,
    /// End to end from the encoder weights (or from scratch without them).
    Finetune,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Probe => "probe",
            Protocol::Finetune => "finetune",
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DetectConfig {
    pub seed: u64,
    /// auto | cpu | cuda:N
    pub device: String,
    /// libtorch intra-op threads (0 = default).
    pub threads: i32,
    pub model: DetectorConfig,
    /// Labelled training scans (nuScenes tree or Waymo folder).
    pub train: DataSource,
    /// Validation scans with labels (None: no validation).
    pub val: Option<DataSource>,
    pub loader: LoaderConfig,
    /// Training augmentations (validation only clips to the range).
    pub augments: Vec<Augment>,
    /// Ground-truth sampling (copy-paste); None = off.
    pub gt_sampling: Option<GtSamplingConfig>,
    /// CBGS class-balanced resampling of the training scans.
    pub cbgs: bool,
    /// CenterPoint's schedule ([`OptimConfig::detection`]); keys not given come from it.
    #[serde(deserialize_with = "detection_optim")]
    pub optim: OptimConfig,
    /// Fraction of training keyframes with labels: max(1, round(f·N)), chosen with the seed.
    pub label_fraction: f64,
    /// Validate every N optimizer steps (0 = only at the end).
    pub val_every: u64,
    /// Save a checkpoint (`ckpt/step_N`, named by `ckpt/LATEST`) every N steps (0 = only at validations and the end).
    pub checkpoint_every: u64,
    /// nuScenes detection config (None = detection_cvpr_2019).
    pub nuscenes_eval: Option<PathBuf>,
    /// Stop this invocation after N optimizer steps with a checkpoint saved (time-sliced or preemptible
    /// jobs: continue with `--resume`). The schedule still spans the whole run.
    pub stop_after: Option<u64>,
    /// The extent probe's head (`probe --task extent` only).
    pub extent: crate::det::extent::ExtentConfig,
    /// Data parallelism, when launched as ranks (`torchrun`; `train::dist`; detection only).
    pub dist: crate::train::dist::DistConfig,
}

impl Default for DetectConfig {
    fn default() -> Self {
        let r = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0];
        DetectConfig {
            seed: 0,
            device: "auto".into(),
            threads: 0,
            model: DetectorConfig::default(),
            train: DataSource::Nuscenes(Default::default()),
            val: None,
            loader: LoaderConfig { batch_size: 4, ..Default::default() },
            augments: vec![
                Augment::Flip { p: 0.5 },
                Augment::RotateZ { max_angle: std::f64::consts::FRAC_PI_4, p: 1.0 },
                Augment::Scale { min: 0.9, max: 1.1 },
                Augment::RangeFilter { min: [r[0], r[1], r[2]], max: [r[3], r[4], r[5]] },
            ],
            gt_sampling: None,
            cbgs: false,
            optim: OptimConfig::detection(),
            label_fraction: 1.0,
            val_every: 0,
            checkpoint_every: 500,
            nuscenes_eval: None,
            stop_after: None,
            extent: Default::default(),
            dist: Default::default(),
        }
    }
}

crate::train::dist::data_parallel_config!(DetectConfig);

impl Validate for DetectConfig {
    fn validate(&self) -> ghostpoint_core::Result<()> {
        // The checks return this crate's error; the trait takes the core one.
        let check = || -> Result<()> {
            self.model.validate()?;
            self.loader.validate("loader")?;
            for (i, a) in self.augments.iter().enumerate() {
                a.validate(&format!("augments[{i}]"))?;
            }
            self.optim.validate("optim")?;
            self.dist.validate()?;
            check_range("label_fraction", self.label_fraction, 0.0, 1.0, false, true)?;
            for (key, src) in [("train", Some(&self.train)), ("val", self.val.as_ref())] {
                if let Some(DataSource::Mcap { .. }) = src {
                    return Err(Error::config(key, "MCAP logs carry no box labels; train and validate on a nuScenes tree or Waymo segments (use `ghostpoint predict` for MCAP)"));
                }
            }
            if let Some(g) = &self.gt_sampling {
                check_range("gt_sampling.p", g.p, 0.0, 1.0, true, true)?;
            }
            crate::util::device::parse_device(&self.device).map(|_| ())
        };
        check().map_err(Into::into)
    }
}

/// Which checkpoint of a finished run (`predict --which`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Which {
    /// The latest (`ckpt/LATEST`).
    Last,
    /// The best by validation (`ckpt/BEST`).
    Best,
}

impl Which {
    pub fn name(self) -> &'static str {
        match self {
            Which::Last => "last",
            Which::Best => "best",
        }
    }
}

/// Load a trained detector from a run directory: `config.yaml` + the model of the checkpoint `which`
/// names (`last`: `ckpt/LATEST`, `best`: `ckpt/BEST`; pre-manifest `ckpt/last` / `ckpt/best` too).
pub fn load_detector(run_dir: &Path, which: Which, device: Device) -> Result<(DetectConfig, VarStore, Detector)> {
    let cfg: DetectConfig = crate::config::load(Some(&run_dir.join("config.yaml")), &[])?;
    let mut vs = VarStore::new(device);
    let det = Detector::new(&vs.root(), &cfg.model)?;
    let pointer = match which {
        Which::Last => ckpt::LATEST,
        Which::Best => ckpt::BEST,
    };
    let root = run_dir.join("ckpt");
    let found = ckpt::find(&root, pointer, Some(which.name()))?
        .ok_or_else(|| Error::data(&root, format!("no {} checkpoint (ckpt/{pointer} names none)", which.name())))?;
    ckpt::load_exact(&mut vs, &found.dir.join("model.safetensors"))?;
    Ok((cfg, vs, det))
}
