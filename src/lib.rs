//! ghostpoint: self-supervised pretraining of LiDAR backbones by hallucinating occluded structure
//! (the GhostPoint method: DOS Softmaps + PointINS centre offsets + a neighbourhood predictor), and its
//! transfer to CenterPoint 3D detection. The only crate of the workspace that links libtorch: the
//! network (`nn`), the pretraining objective (`ssl`), the detector (`det`), the training kit (`train`),
//! the job configs (`jobs`), the jobs (`tasks`) and the CLI. The stages before and beside it live in their own crates and are
//! re-exported here under their old paths: `config`, `geom` (ghostpoint-core), `data`
//! (ghostpoint-formats, with the simulator of ghostpoint-synth as `data::synth`), `eval`
//! (ghostpoint-eval), `viz` (ghostpoint-viz), `records` (ghostpoint-core). Dependency order: `geom`,
//! `config`, `records` → `data` → `eval`, `viz` (and the simulator) → `nn` → `ssl`, `det` (with `train`)
//! → `jobs` → `tasks` → `cli`; a run's files (`records`) flow back from `tasks` to `report` and `viz`. See docs/ARCHITECTURE.md.
pub mod cli;
pub mod det;
pub mod error;
pub mod jobs;
pub mod nn;
pub mod seg;
pub mod ssl;
pub mod tasks;
pub mod train;
pub mod util;

pub use ghostpoint_core::{config, geom, records};
pub use ghostpoint_eval::eval;
#[doc(hidden)]
pub use ghostpoint_formats::testing;
pub use ghostpoint_viz::viz;

/// The dataset readers and loader (ghostpoint-formats) and the synthetic world (ghostpoint-synth).
pub mod data {
    pub use ghostpoint_formats::data::*;
    pub use ghostpoint_synth::synth;
}

pub use error::{Error, Result};
