//! The rows and files a run writes and `report`, `viz` and users' scripts read back: one `Serialize` /
//! `Deserialize` struct each, shared by the writer and every reader, so that a key is spelled once.
//!
//! * [`pretrain::PretrainRow`]: a pretraining (and distillation) run's `metrics.jsonl` line.
//! * [`detect::DetectRow`]: a probe / finetune run's `metrics.jsonl` line.
//! * [`detect::ValRow`]: a probe / finetune run's `val.jsonl` line (nuScenes or Waymo metrics).
//! * [`detect::LabelSubset`]: a probe / finetune run's `label_subset.json`.
//! * [`run::RunInfo`]: every run's `run.json`.
//!
//! The JSON keys are the published ones (`loss.total`, `time.*`, `mAP`, …); fields a row of an older
//! build lacks read as their default.
use crate::error::{Error, Result};
use std::path::Path;

pub mod detect;
pub mod pretrain;
pub mod run;

/// Every row of a JSON-lines file as `T` (blank lines skipped), or an error naming the file and the
/// line that is not `what`. A name ending in `.gz` is gunzipped first.
pub fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<Vec<T>> {
    let bytes = crate::util::files::read_decompressed(path)?;
    let text = String::from_utf8(bytes).map_err(|e| Error::data(path, format!("not UTF-8 text: {e}")))?;
    parse_jsonl(&text, path, what)
}

/// [`read_jsonl`] of text already read from `path`.
pub fn parse_jsonl<T: serde::de::DeserializeOwned>(text: &str, path: &Path, what: &str) -> Result<Vec<T>> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| Error::data(path, format!("line {}: not {what}: {e}", i + 1))))
        .collect()
}
