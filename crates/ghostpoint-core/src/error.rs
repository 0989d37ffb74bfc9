//! The error type of the crates that do not link libtorch (the `ghostpoint` crate wraps it with a
//! libtorch variant). Every variant names what was wrong and where (file, record, key),
//! and maps to the process exit code: 2 for usage/config errors, 1 for runtime/data errors.
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A bad command line, config file or override: exit code 2.
    #[error("config error: {key}: {msg}")]
    Config { key: String, msg: String },
    /// Bad input data: names the file (and record / byte offset / token inside it).
    #[error("data error: {path}: {msg}")]
    Data { path: String, msg: String },
    /// An I/O failure on a named path.
    #[error("i/o error: {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// A training run stopped by SIGINT / SIGTERM after writing its checkpoint: exit code 128 + signal.
    #[error("{msg}")]
    Interrupted { signal: i32, msg: String },
    /// A runtime failure that is neither of the above (diverged loss, internal invariant, ...).
    #[error("{0}")]
    Runtime(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn config(key: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Config { key: key.into(), msg: msg.into() }
    }
    pub fn data(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Data { path: path.as_ref().display().to_string(), msg: msg.into() }
    }
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().to_path_buf(), source }
    }
    pub fn runtime(msg: impl Into<String>) -> Self {
        Error::Runtime(msg.into())
    }
    /// Process exit code: 2 usage/config, 128 + signal for an interrupted run (130 SIGINT, 143 SIGTERM),
    /// 1 everything else.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Config { .. } => 2,
            Error::Interrupted { signal, .. } => 128 + signal,
            _ => 1,
        }
    }
}

/// Attach a path to an `std::io::Result`.
pub trait IoContext<T> {
    fn at(self, path: impl AsRef<Path>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn at(self, path: impl AsRef<Path>) -> Result<T> {
        self.map_err(|e| Error::io(path, e))
    }
}
