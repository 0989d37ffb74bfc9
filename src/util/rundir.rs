//! Run directories: every job that produces results writes `config.yaml` (resolved), `run.json`
//! (command, method, protocol, label fraction, dataset, parent run), `metrics.jsonl` and its outputs.
use crate::error::{Error, IoContext, Result};
use crate::util::fsx;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// What `run.json` records about a job.
#[derive(Debug, Clone, Serialize, serde::Deserialize, Default)]
pub struct RunInfo {
    pub command: String,
    pub method: Option<String>,
    pub protocol: Option<String>,
    pub label_fraction: Option<f64>,
    pub dataset: Option<String>,
    pub parent_run: Option<String>,
    pub argv: Vec<String>,
    pub started_utc: String,
    pub ghostpoint_version: String,
}

pub struct RunDir {
    pub path: PathBuf,
    metrics: Option<std::fs::File>,
}

/// UTC timestamp `YYYYMMDD-HHMMSS` without a date crate (civil-from-days, Howard Hinnant's algorithm).
pub fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (y, m, d, hh, mm, ss) = civil(secs as i64);
    format!("{y:04}{m:02}{d:02}-{hh:02}{mm:02}{ss:02}")
}

/// ISO-8601 UTC time.
pub fn utc_iso() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (y, m, d, hh, mm, ss) = civil(secs as i64);
    format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}Z")
}

fn civil(secs: i64) -> (i64, u32, u32, u32, u32, u32) {
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = if m <= 2 { y + 1 } else { y };
    (y, m, d, (rem / 3600) as u32, ((rem % 3600) / 60) as u32, (rem % 60) as u32)
}

impl RunDir {
    /// Create (or reuse, for resume) a run directory. `None` gives `runs/<command>-<UTC stamp>`.
    pub fn create(command: &str, dir: Option<&Path>) -> Result<RunDir> {
        let path = match dir {
            Some(d) => d.to_path_buf(),
            None => PathBuf::from("runs").join(format!("{command}-{}", utc_stamp())),
        };
        std::fs::create_dir_all(&path).at(&path)?;
        Ok(RunDir { path, metrics: None })
    }

    pub fn join(&self, rel: impl AsRef<Path>) -> PathBuf {
        self.path.join(rel)
    }

    /// Write the resolved config as YAML.
    pub fn write_config<T: Serialize>(&self, cfg: &T) -> Result<()> {
        let text = serde_yaml::to_string(cfg).map_err(|e| Error::runtime(format!("yaml: {e}")))?;
        fsx::write_atomic(self.join("config.yaml"), text.as_bytes())
    }

    pub fn write_info(&self, info: &RunInfo) -> Result<()> {
        fsx::write_json_atomic(self.join("run.json"), info)
    }

    /// Append one JSON object as a line to `metrics.jsonl` (flushed per line).
    pub fn log_metrics<T: serde::Serialize>(&mut self, row: &T) -> Result<()> {
        let p = self.join("metrics.jsonl");
        if self.metrics.is_none() {
            let f = std::fs::OpenOptions::new().create(true).append(true).open(&p).at(&p)?;
            self.metrics = Some(f);
        }
        let f = self.metrics.as_mut().expect("opened above");
        let mut line = serde_json::to_vec(row).map_err(|e| Error::runtime(format!("json: {e}")))?;
        line.push(b'\n');
        f.write_all(&line).at(&p)
    }
}

impl RunInfo {
    pub fn new(command: &str) -> RunInfo {
        RunInfo {
            command: command.to_string(),
            argv: std::env::args().collect(),
            started_utc: utc_iso(),
            ghostpoint_version: env!("CARGO_PKG_VERSION").to_string(),
            ..Default::default()
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn civil_dates() {
        assert_eq!(super::civil(0), (1970, 1, 1, 0, 0, 0));
        assert_eq!(super::civil(951_782_400), (2000, 2, 29, 0, 0, 0));
        assert_eq!(super::civil(1_797_166_861), (2026, 12, 13, 13, 1, 1));
    }
}
