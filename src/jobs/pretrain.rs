//! The pretraining job's config (`configs/pretrain/*.yaml`, `ghostpoint pretrain` and `bench
//! pretrain`): the encoder, the objective, the data and how they are trained. Every key has the
//! paper's default; `--set key=value` overrides one.
use crate::config::Validate;
use crate::data::loader::LoaderConfig;
use crate::data::nuscenes::source::NuScenesView;
use crate::data::source::DataSource;
use crate::data::transforms::Augment;
use crate::error::{Error, Result};
use crate::nn::ptv3::Ptv3Config;
use crate::nn::spunet::SpUnetConfig;
use crate::ssl::config::SslConfig;
use crate::ssl::objective::LossGrid;
use crate::train::kit::OptimConfig;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PretrainConfig {
    pub seed: u64,
    /// auto | cpu | cuda:N
    pub device: String,
    /// The encoder (encoder-only with up-cast; default nuScenes-base, C = 896 at 0.2 m).
    pub model: Ptv3Config,
    /// Pretrain CenterPoint's sparse CNN instead (`cnn: {type: spunet, …}`; the paper's "Pretrain"
    /// rows of its CNN table): its hypercolumns at the loss cells are the features (`ssl::cnn`);
    /// `model` then only sets the input grid, the loss cell and the predictor's orders.
    pub cnn: Option<SpUnetConfig>,
    pub ssl: SslConfig,
    pub data: DataSource,
    pub loader: LoaderConfig,
    /// Per-view augmentations (two independent views per scan).
    pub augments: Vec<Augment>,
    pub optim: OptimConfig,
    /// Checkpoint every N optimizer steps (0 = only at the end).
    pub checkpoint_every: u64,
    /// libtorch intra-op threads (0 = libtorch's default). Fix it for bit-identical resumes.
    pub threads: i32,
    /// Measure hallucination quality against ground-truth boxes when the source has them (logged as
    /// `halluc.*`; the boxes never reach the losses).
    pub measure_hallucination: bool,
    /// Write the internals of the first two views every N steps to `dumps/step_N.safetensors` (0 = off).
    pub dump_every: u64,
    /// Data parallelism, when launched as ranks (`torchrun`; `train::dist`).
    pub dist: crate::train::dist::DistConfig,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        PretrainConfig {
            seed: 0,
            device: "auto".into(),
            model: Ptv3Config::default(),
            cnn: None,
            ssl: SslConfig::default(),
            data: DataSource::Nuscenes(NuScenesView::default()),
            loader: LoaderConfig { batch_size: 16, ..Default::default() },
            augments: crate::data::transforms::standard_augments(),
            optim: OptimConfig::default(),
            checkpoint_every: 1000,
            threads: 0,
            measure_hallucination: true,
            dump_every: 0,
            dist: Default::default(),
        }
    }
}

crate::train::dist::data_parallel_config!(PretrainConfig);

impl Validate for PretrainConfig {
    fn validate(&self) -> ghostpoint_core::Result<()> {
        // The checks return this crate's error; the trait takes the core one.
        let check = || -> Result<()> {
            self.model.validate_at("model")?;
            self.ssl.validate("ssl")?;
            self.loader.validate("loader")?;
            for (i, a) in self.augments.iter().enumerate() {
                a.validate(&format!("augments[{i}]"))?;
            }
            self.optim.validate("optim")?;
            self.dist.validate()?;
            if self.optim.encoder_lr_scale != 1.0 {
                return Err(Error::config(
                    "optim.encoder_lr_scale",
                    "pretraining trains every part at one lr; the scale is for detection finetune",
                ));
            }
            if let Some(c) = &self.cnn {
                c.validate().map_err(|e| Error::config("cnn", e.to_string()))?;
                if c.in_channels != crate::data::scan::POINT_FEATS as i64 {
                    return Err(Error::config("cnn.in_channels", format!("{}; our points carry 5 features", c.in_channels)));
                }
            }
            let grid = LossGrid::from_model(&self.model)?;
            self.ssl.check_mask_size("ssl", grid.cell())?;
            crate::util::device::parse_device(&self.device).map(|_| ())
        };
        check().map_err(Into::into)
    }
}
