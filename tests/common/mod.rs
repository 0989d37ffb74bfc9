//! Shared helpers for integration tests.
#![allow(dead_code)]
use std::path::PathBuf;

/// The shared data folder from GHOSTPOINT_SHARED, or None (and a visible skip message).
pub fn shared(test: &str) -> Option<PathBuf> {
    match std::env::var("GHOSTPOINT_SHARED") {
        Ok(p) if !p.is_empty() => Some(PathBuf::from(p)),
        _ => {
            eprintln!("SKIPPED {test}: GHOSTPOINT_SHARED is unset (scripts/test and .ci/run export it)");
            None
        }
    }
}

/// A fresh scratch directory under the target dir.
pub fn scratch(name: &str) -> PathBuf {
    let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).expect("create scratch dir");
    base
}
