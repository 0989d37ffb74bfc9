//! The `ghostpoint` crate's error: the core error of the crates without libtorch (which names the
//! file, record or key and sets the exit code), or a libtorch failure. The split keeps tch out of the
//! other crates; the orphan rule puts the `From<TchError>` here.
pub use ghostpoint_core::error::Error as CoreError;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Core(#[from] CoreError),
    /// A libtorch failure: exit code 1.
    #[error("torch error: {0}")]
    Torch(#[from] tch::TchError),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn config(key: impl Into<String>, msg: impl Into<String>) -> Self {
        CoreError::config(key, msg).into()
    }
    pub fn data(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        CoreError::data(path, msg).into()
    }
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        CoreError::io(path, source).into()
    }
    pub fn runtime(msg: impl Into<String>) -> Self {
        CoreError::runtime(msg).into()
    }
    /// Process exit code: the core error's (2 usage/config, 128 + signal for an interrupted run, 1
    /// otherwise); 1 for a libtorch failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Core(e) => e.exit_code(),
            Error::Torch(_) => 1,
        }
    }
}

/// Back into the core error where a core interface (a loader's `prepare`, an atomic-write closure)
/// takes it: a libtorch failure becomes a runtime error with the same message.
impl From<Error> for CoreError {
    fn from(e: Error) -> CoreError {
        match e {
            Error::Core(c) => c,
            Error::Torch(t) => CoreError::runtime(format!("torch error: {t}")),
        }
    }
}

/// Attach a path to an `std::io::Result` (this crate's error; ghostpoint-core has its own).
pub trait IoContext<T> {
    fn at(self, path: impl AsRef<Path>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn at(self, path: impl AsRef<Path>) -> Result<T> {
        self.map_err(|e| Error::io(path, e))
    }
}
