//! `run.json`: what every job that produces results records about itself, written when the run
//! starts and read by `report` (and by a detection run about its parent pretraining run).
use serde::{Deserialize, Serialize};

/// What `run.json` records about a job. Keys an older build did not write read as their default.
#[derive(Debug, Clone, Serialize, Deserialize, Default, PartialEq)]
#[serde(default)]
pub struct RunInfo {
    /// The subcommand: `pretrain`, `probe`, `finetune`, `bench loader`, …
    pub command: String,
    /// Pretraining method (`dos`, `pointins`, `ghostpoint`), or for detection the encoder's origin
    /// (`scratch`, `random`, or the parent's method).
    pub method: Option<String>,
    /// `probe` | `finetune` (detection runs).
    pub protocol: Option<String>,
    pub label_fraction: Option<f64>,
    /// The data the run trained on, in words.
    pub dataset: Option<String>,
    /// The pretraining run whose encoder a detection run started from.
    pub parent_run: Option<String>,
    /// The command line.
    pub argv: Vec<String>,
    pub started_utc: String,
    pub ghostpoint_version: String,
    /// Ranks of a data-parallel run (1 for a plain run; files of older builds read as 1).
    #[serde(default = "one")]
    pub world_size: usize,
}

fn one() -> usize {
    1
}

impl RunInfo {
    /// The record of a job starting now with this process's command line.
    pub fn new(command: &str) -> RunInfo {
        RunInfo {
            command: command.to_string(),
            argv: std::env::args().collect(),
            started_utc: crate::util::clock::utc_iso(),
            ghostpoint_version: env!("CARGO_PKG_VERSION").to_string(),
            world_size: 1,
            ..Default::default()
        }
    }

    /// The file stem of `--config` in `argv`, if any.
    pub fn config_stem(&self) -> Option<String> {
        let i = self.argv.iter().position(|a| a == "--config")?;
        Some(std::path::Path::new(self.argv.get(i + 1)?).file_stem()?.to_string_lossy().into_owned())
    }
}
