//! Run directories: every job that produces results writes `config.yaml` (resolved), `run.json`
//! (command, method, protocol, label fraction, dataset, parent run), `metrics.jsonl` and its outputs.
use crate::error::{Error, IoContext, Result};
use crate::util::files;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

pub use crate::records::run::RunInfo;

pub struct RunDir {
    pub path: PathBuf,
    metrics: Option<std::fs::File>,
    /// The held exclusive lock on `.lock` (training runs), released when the run ends.
    _lock: Option<std::fs::File>,
    /// A data-parallel rank other than 0: it reads the directory (a resume's checkpoint) but
    /// writes nothing; rank 0 writes the run's files.
    follower: bool,
}

/// How a training command was asked to use its run directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A new run: the directory must be absent or empty.
    Fresh,
    /// `--force`: a new run in a directory whose old contents are deleted.
    Force,
    /// `--resume`: continue the run in the directory.
    Resume,
}

impl Mode {
    /// From the `--resume` / `--force` flags (which exclude each other).
    pub fn from_flags(resume: bool, force: bool) -> Result<Mode> {
        match (resume, force) {
            (true, true) => Err(Error::config("--force", "cannot be combined with --resume")),
            (true, false) => Ok(Mode::Resume),
            (false, true) => Ok(Mode::Force),
            (false, false) => Ok(Mode::Fresh),
        }
    }
}

/// Config keys a resume may change (recorded in `resumes.jsonl`); `optim.max_steps` only upwards.
pub const RESUME_MAY_CHANGE: &[&str] = &[
    "optim.max_steps",
    "loader.workers",
    "loader.prefetch",
    "loader.on_bad_scan",
    "threads",
    "device",
    "checkpoint_every",
    "dump_every",
    "stop_after",
    "dist.timeout_s",
    "dist.check_every",
    "dist.bucket_mb",
];

pub use crate::util::clock::{utc_iso, utc_stamp};

/// A training run as [`RunDir::start_training`] left it.
pub struct Started {
    pub run: RunDir,
    /// The settings a resume changed (key, saved, now), for `record_resume`.
    pub changed: Vec<(String, String, String)>,
    /// No `config.yaml` was there: this invocation starts the run.
    pub new_run: bool,
}

impl RunDir {
    /// Create (or reuse, for resume) a run directory. `None` gives `runs/<command>-<UTC stamp>`.
    pub fn create(command: &str, dir: Option<&Path>) -> Result<RunDir> {
        let path = match dir {
            Some(d) => d.to_path_buf(),
            None => PathBuf::from("runs").join(format!("{command}-{}", utc_stamp())),
        };
        std::fs::create_dir_all(&path).at(&path)?;
        Ok(RunDir { path, metrics: None, _lock: None, follower: false })
    }

    /// The common start of a training job (`pretrain`, `distill`, `probe`, `finetune`): the mode from
    /// the flags, the directory opened under its lock, the signal handler installed, a resumed
    /// config compared with the saved one, libtorch's threads set (`threads` > 0), and `config.yaml`
    /// written for a new run (a resume writes it only after its checkpoint has loaded).
    pub fn start_training<T: Serialize + Default>(
        command: &str,
        run_dir: Option<&Path>,
        resume: Option<&Path>,
        force: bool,
        cfg: &T,
        threads: i32,
    ) -> Result<Started> {
        let mode = Mode::from_flags(resume.is_some(), force)?;
        let run = RunDir::open_training(command, resume.or(run_dir), mode)?;
        crate::util::signal::install();
        let changed = if mode == Mode::Resume { run.check_resume_config(cfg)? } else { vec![] };
        let new_run = mode != Mode::Resume || !run.join("config.yaml").exists();
        if threads > 0 {
            tch::set_num_threads(threads);
        }
        if new_run {
            run.write_config(cfg)?;
        }
        Ok(Started { run, changed, new_run })
    }

    /// The run directory as a data-parallel rank other than 0 sees it: `dir` (the `--resume` or
    /// `--run-dir` path, if any) is read, nothing is written or locked, and the signal handler is
    /// installed as [`RunDir::start_training`] does. Rank 0 opens the directory itself.
    pub fn follower(dir: Option<&Path>, threads: i32) -> Started {
        crate::util::signal::install();
        if threads > 0 {
            tch::set_num_threads(threads);
        }
        let path = dir.map(Path::to_path_buf).unwrap_or_default();
        Started { run: RunDir { path, metrics: None, _lock: None, follower: true }, changed: vec![], new_run: false }
    }

    /// Open a training run directory under an exclusive lock (`.lock`; a second process on the same
    /// directory is refused). `Fresh` refuses a non-empty directory, `Force` empties it, `Resume`
    /// requires it to exist. Nothing but the lock file is written here.
    pub fn open_training(command: &str, dir: Option<&Path>, mode: Mode) -> Result<RunDir> {
        let path = match dir {
            Some(d) => d.to_path_buf(),
            None => PathBuf::from("runs").join(format!("{command}-{}", utc_stamp())),
        };
        if mode == Mode::Resume && !path.is_dir() {
            return Err(Error::config("--resume", format!("{}: no such run directory to resume", path.display())));
        }
        std::fs::create_dir_all(&path).at(&path)?;
        let lock_path = path.join(".lock");
        let lock = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(&lock_path).at(&lock_path)?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(Error::runtime(format!(
                    "{}: another ghostpoint process is running in this directory (it holds {})",
                    path.display(),
                    lock_path.display()
                )))
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&lock_path, e)),
        }
        let others: Vec<PathBuf> = std::fs::read_dir(&path)
            .at(&path)?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.file_name() != Some(".lock".as_ref()))
            .collect();
        match mode {
            Mode::Fresh if !others.is_empty() => {
                let names: Vec<String> =
                    others.iter().take(4).filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned())).collect();
                return Err(Error::config(
                    "--run-dir",
                    format!(
                        "{} is not empty ({}{}); continue that run with --resume {}, or pass --force to delete it and start over",
                        path.display(),
                        names.join(", "),
                        if others.len() > 4 { ", …" } else { "" },
                        path.display()
                    ),
                ));
            }
            Mode::Force => {
                for p in others {
                    if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) }.at(&p)?;
                }
            }
            _ => {}
        }
        Ok(RunDir { path, metrics: None, _lock: Some(lock), follower: false })
    }

    /// On resume: compare `cfg` with the run's `config.yaml` (before anything is written). Keys in
    /// [`RESUME_MAY_CHANGE`] may differ (`optim.max_steps` only grow) and are returned as
    /// `(key, old, new)`; any other difference is a config error naming the key. A run directory
    /// without `config.yaml` (killed before writing it) has nothing to compare.
    pub fn check_resume_config<T: Serialize + Default>(&self, cfg: &T) -> Result<Vec<(String, String, String)>> {
        let p = self.join("config.yaml");
        let Ok(text) = std::fs::read_to_string(&p) else { return Ok(vec![]) };
        let old: serde_yaml::Value = serde_yaml::from_str(&text).map_err(|e| Error::data(&p, format!("invalid YAML: {e}")))?;
        // Through YAML text, as config.yaml was written (an f32 0.05 is `0.05` there, 0.0500000007 as a value).
        let new_text = serde_yaml::to_string(cfg).map_err(|e| Error::runtime(format!("yaml: {e}")))?;
        let new: serde_yaml::Value = serde_yaml::from_str(&new_text).map_err(|e| Error::runtime(format!("yaml: {e}")))?;
        let (mut a, mut b, mut defaults) = (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
        flatten("", &old, &mut a);
        flatten("", &new, &mut b);
        // A setting newer than the saved config (absent there) is unchanged at its default.
        let default_text = serde_yaml::to_string(&T::default()).map_err(|e| Error::runtime(format!("yaml: {e}")))?;
        let default: serde_yaml::Value = serde_yaml::from_str(&default_text).map_err(|e| Error::runtime(format!("yaml: {e}")))?;
        flatten("", &default, &mut defaults);
        let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
        let mut changed = Vec::new();
        for k in keys {
            let (x, y) =
                (a.get(k).cloned().unwrap_or_else(|| "absent".into()), b.get(k).cloned().unwrap_or_else(|| "absent".into()));
            if x == y || (!a.contains_key(k) && b.get(k) == defaults.get(k)) {
                continue;
            }
            let allowed = RESUME_MAY_CHANGE.contains(&k.as_str());
            if !allowed || (k == "optim.max_steps" && !grows(&x, &y)) {
                return Err(Error::config(
                    k.clone(),
                    format!(
                        "{x} in {} but {y} now; {}",
                        p.display(),
                        if allowed {
                            "a resume may only raise max_steps"
                        } else {
                            "a resume must keep this setting (start a new run to change it)"
                        }
                    ),
                ));
            }
            changed.push((k.clone(), x, y));
        }
        Ok(changed)
    }

    /// Append scans skipped under `loader.on_bad_scan: skip` to `skipped_scans.jsonl`, with the
    /// optimizer step whose batch they were left out of (so a resume trims them like the metrics);
    /// the first is also logged as a warning.
    pub fn record_skipped(&self, step: u64, skipped: &[crate::data::loader::SkippedScan]) -> Result<()> {
        use std::io::Write as _;
        if skipped.is_empty() || self.follower {
            return Ok(());
        }
        let p = self.join("skipped_scans.jsonl");
        let first = !p.exists();
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&p).at(&p)?;
        for s in skipped {
            if first {
                tracing::warn!("skipping bad scan {} ({}); every skipped scan is listed in {}", s.scan, s.error, p.display());
            }
            let row = serde_json::json!({"step": step, "epoch": s.epoch, "scan": s.scan, "error": s.error});
            writeln!(f, "{row}").at(&p)?;
        }
        Ok(())
    }

    /// Record a resume (and the settings it changed) in `resumes.jsonl`.
    pub fn record_resume(&self, step: u64, changed: &[(String, String, String)]) -> Result<()> {
        use std::io::Write as _;
        if self.follower {
            return Ok(());
        }
        let p = self.join("resumes.jsonl");
        let row = serde_json::json!({
            "utc": utc_iso(), "step": step, "argv": std::env::args().collect::<Vec<_>>(),
            "changed": changed.iter().map(|(k, a, b)| serde_json::json!({"key": k, "was": a, "now": b})).collect::<Vec<_>>(),
        });
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&p).at(&p)?;
        writeln!(f, "{row}").at(&p)?;
        f.sync_all().at(&p)
    }

    /// Whether this process writes the run's files (not a follower rank).
    pub fn writes(&self) -> bool {
        !self.follower
    }

    pub fn join(&self, rel: impl AsRef<Path>) -> PathBuf {
        self.path.join(rel)
    }

    /// Write the resolved config as YAML.
    pub fn write_config<T: Serialize>(&self, cfg: &T) -> Result<()> {
        if self.follower {
            return Ok(());
        }
        let text = serde_yaml::to_string(cfg).map_err(|e| Error::runtime(format!("yaml: {e}")))?;
        Ok(files::write_atomic(self.join("config.yaml"), text.as_bytes())?)
    }

    pub fn write_info(&self, info: &RunInfo) -> Result<()> {
        if self.follower {
            return Ok(());
        }
        Ok(files::write_json_atomic(self.join("run.json"), info)?)
    }

    /// Append one JSON object as a line to `metrics.jsonl` (flushed per line).
    pub fn log_metrics<T: serde::Serialize>(&mut self, row: &T) -> Result<()> {
        if self.follower {
            return Ok(());
        }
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

/// Leaves of a YAML tree by dotted key path, each rendered as YAML text (sequences are one leaf).
fn flatten(prefix: &str, v: &serde_yaml::Value, out: &mut BTreeMap<String, String>) {
    match v {
        serde_yaml::Value::Mapping(m) if !m.is_empty() => {
            for (k, v) in m {
                let k = k
                    .as_str()
                    .map(|s| s.to_string())
                    .unwrap_or_else(|| serde_yaml::to_string(k).unwrap_or_default().trim().to_string());
                flatten(&if prefix.is_empty() { k } else { format!("{prefix}.{k}") }, v, out);
            }
        }
        _ => {
            out.insert(prefix.to_string(), serde_yaml::to_string(v).unwrap_or_default().trim().to_string());
        }
    }
}

/// Whether `max_steps` went from `old` to `new` without shrinking (`null` = no cap).
fn grows(old: &str, new: &str) -> bool {
    match (old.parse::<u64>(), new.parse::<u64>()) {
        (Ok(a), Ok(b)) => b >= a,
        (Ok(_), Err(_)) => new == "null",
        _ => false,
    }
}

/// Cut a JSON-lines log back to its rows with `step` ≤ `max_step` (on resume, so the resumed run does
/// not repeat steps); a partial or unparsable line (a kill mid-write) ends the kept part. Rewritten
/// atomically; returns the number of rows dropped. A missing file is left missing.
pub fn trim_jsonl(path: &Path, max_step: u64) -> Result<usize> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(0) };
    let mut kept = String::new();
    let mut total = 0;
    let mut n_kept = 0;
    let mut ok = true;
    for line in text.split_inclusive('\n') {
        total += 1;
        if !ok || !line.ends_with('\n') {
            ok = false;
            continue;
        }
        let step = serde_json::from_str::<serde_json::Value>(line).ok().and_then(|v| v["step"].as_u64());
        match step {
            Some(s) if s <= max_step => {
                kept.push_str(line);
                n_kept += 1;
            }
            _ => ok = false,
        }
    }
    if n_kept < total {
        files::write_atomic(path, kept.as_bytes())?;
    }
    Ok(total - n_kept)
}

#[cfg(test)]
mod tests {
    #[test]
    fn trim_keeps_rows_up_to_the_step_and_drops_a_torn_line() {
        let d = std::env::temp_dir().join(format!("gp-trim-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("m.jsonl");
        std::fs::write(&p, "{\"step\":1}\n{\"step\":2}\n{\"step\":3}\n{\"st").unwrap();
        assert_eq!(super::trim_jsonl(&p, 2).unwrap(), 2);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "{\"step\":1}\n{\"step\":2}\n");
        assert_eq!(super::trim_jsonl(&p, 0).unwrap(), 2);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "");
        assert_eq!(super::trim_jsonl(&d.join("absent.jsonl"), 0).unwrap(), 0);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn run_dirs_refuse_reuse_lock_and_compare_configs() {
        use super::{Mode, RunDir};
        let d = std::env::temp_dir().join(format!("gp-rundir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let run = RunDir::open_training("t", Some(&d), Mode::Fresh).unwrap();
        // The same directory from a second open while the first holds the lock.
        let e = RunDir::open_training("t", Some(&d), Mode::Resume).err().unwrap().to_string();
        assert!(e.contains("another ghostpoint process"), "{e}");
        #[derive(serde::Serialize, Default)]
        struct O {
            max_steps: Option<u64>,
            lr: f32,
        }
        #[derive(serde::Serialize, Default)]
        struct C {
            seed: u64,
            threads: i32,
            optim: O,
        }
        /// A newer build's config: one more setting, `extra` (default 0).
        #[derive(serde::Serialize, Default)]
        struct Newer {
            seed: u64,
            threads: i32,
            optim: O,
            extra: u8,
        }
        run.write_config(&C { seed: 1, threads: 1, optim: O { max_steps: Some(4), lr: 0.1 } }).unwrap();
        drop(run);
        let e = RunDir::open_training("t", Some(&d), Mode::Fresh).err().unwrap().to_string();
        assert!(e.contains("config.yaml") && e.contains("--resume") && e.contains("--force"), "{e}");
        let run = RunDir::open_training("t", Some(&d), Mode::Resume).unwrap();
        let ok = run.check_resume_config(&C { seed: 1, threads: 2, optim: O { max_steps: Some(6), lr: 0.1 } }).unwrap();
        assert_eq!(ok, vec![("optim.max_steps".into(), "4".into(), "6".into()), ("threads".into(), "1".into(), "2".into())]);
        let e = run.check_resume_config(&C { seed: 2, threads: 1, optim: O { max_steps: Some(4), lr: 0.1 } }).unwrap_err();
        assert!(e.to_string().contains("seed") && e.exit_code() == 2, "{e}");
        let e = run.check_resume_config(&C { seed: 1, threads: 1, optim: O { max_steps: Some(3), lr: 0.1 } }).unwrap_err();
        assert!(e.to_string().contains("optim.max_steps") && e.to_string().contains("raise"), "{e}");
        assert!(run.check_resume_config(&C { seed: 1, threads: 1, optim: O { max_steps: None, lr: 0.1 } }).is_ok());
        let e = run.check_resume_config(&C { seed: 1, threads: 1, optim: O { max_steps: Some(4), lr: 0.2 } }).unwrap_err();
        assert!(e.to_string().contains("optim.lr"), "{e}");
        // A setting the saved config predates: unchanged at its default, refused at another value.
        let o = || O { max_steps: Some(4), lr: 0.1 };
        assert_eq!(run.check_resume_config(&Newer { seed: 1, threads: 1, optim: o(), extra: 0 }).unwrap(), vec![]);
        let e = run.check_resume_config(&Newer { seed: 1, threads: 1, optim: o(), extra: 3 }).unwrap_err().to_string();
        assert!(e.contains("extra") && e.contains("absent"), "{e}");
        drop(run);
        // --force empties it.
        drop(RunDir::open_training("t", Some(&d), Mode::Force).unwrap());
        let names: Vec<_> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from(".lock")]);
        assert!(RunDir::open_training("t", Some(&d.join("nope")), Mode::Resume).is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
