//! The distillation job's config (`configs/distill/*.yaml`, `ghostpoint distill --teacher T`): the
//! CNN student, the data and how it is trained. The views, masks and loss hyperparameters are the
//! teacher's pretraining config (read from its run), so the student learns on the recipe the
//! teacher was trained with.
use crate::config::Validate;
use crate::data::loader::LoaderConfig;
use crate::data::source::DataSource;
use crate::error::{Error, Result};
use crate::nn::spunet::SpUnetConfig;
use crate::train::kit::OptimConfig;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DistillConfig {
    pub seed: u64,
    /// auto | cpu | cuda:N
    pub device: String,
    /// libtorch intra-op threads (0 = libtorch's default). Fix it for bit-identical resumes.
    pub threads: i32,
    /// The CNN student (OpenPCDet's `VoxelResBackBone8x`); the detection config that loads the
    /// exported encoder needs the same `model.encoder`.
    pub student: SpUnetConfig,
    /// Unlabelled scans (None: the teacher's pretraining data).
    pub data: Option<DataSource>,
    pub loader: LoaderConfig,
    pub optim: OptimConfig,
    /// Checkpoint every N optimizer steps (0 = only at the end).
    pub checkpoint_every: u64,
    /// GhostPoint's predictor-level terms for the student: a predictor of its own on Q around the
    /// teacher's instances, against the teacher encoder's targets on occupied cells and the frozen
    /// teacher predictor's on Q_unobs (GhostPoint teachers only).
    pub predictor: bool,
    /// Write the step's internals every N steps to `dumps/step_N.safetensors` (`ghostpoint viz dump`
    /// reads them; 0 = off).
    pub dump_every: u64,
    /// Data parallelism, when launched as ranks (`torchrun`; `train::dist`).
    pub dist: crate::train::dist::DistConfig,
}

impl Default for DistillConfig {
    fn default() -> Self {
        DistillConfig {
            seed: 0,
            device: "auto".into(),
            threads: 0,
            student: SpUnetConfig::default(),
            data: None,
            loader: LoaderConfig { batch_size: 4, ..Default::default() },
            optim: OptimConfig::default(),
            checkpoint_every: 1000,
            predictor: false,
            dump_every: 0,
            dist: Default::default(),
        }
    }
}

crate::train::dist::data_parallel_config!(DistillConfig);

impl Validate for DistillConfig {
    fn validate(&self) -> ghostpoint_core::Result<()> {
        let check = || -> Result<()> {
            self.student.validate().map_err(|e| Error::config("student", e.to_string()))?;
            self.loader.validate("loader")?;
            self.optim.validate("optim")?;
            self.dist.validate()?;
            if self.optim.encoder_lr_scale != 1.0 {
                return Err(Error::config("optim.encoder_lr_scale", "distillation trains every part at one lr"));
            }
            crate::util::device::parse_device(&self.device).map(|_| ())
        };
        check().map_err(Into::into)
    }
}
