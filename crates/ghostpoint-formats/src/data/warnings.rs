//! Counted warnings for recoverable bad input (non-finite points, empty scans): the first occurrence of
//! each kind is logged with its file, and the totals are reported at the end of a job.
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, Default)]
pub struct LoadWarnings {
    pub non_finite_points: AtomicU64,
    pub files_with_non_finite: AtomicU64,
    pub empty_scans: AtomicU64,
}

impl LoadWarnings {
    pub fn non_finite(&self, file: &std::path::Path, n: usize) {
        if n == 0 {
            return;
        }
        if self.files_with_non_finite.fetch_add(1, Ordering::Relaxed) == 0 {
            tracing::warn!("{}: dropped {n} points with NaN/inf values (further files are counted, not logged)", file.display());
        }
        self.non_finite_points.fetch_add(n as u64, Ordering::Relaxed);
    }

    pub fn empty(&self, what: &str) {
        if self.empty_scans.fetch_add(1, Ordering::Relaxed) == 0 {
            tracing::warn!("{what}: empty scan (no points); further empty scans are counted, not logged");
        }
    }

    /// One line for the end of a job, or None when nothing happened.
    pub fn summary(&self) -> Option<String> {
        let nf = self.non_finite_points.load(Ordering::Relaxed);
        let files = self.files_with_non_finite.load(Ordering::Relaxed);
        let empty = self.empty_scans.load(Ordering::Relaxed);
        if nf == 0 && empty == 0 {
            return None;
        }
        Some(format!("warnings: {nf} non-finite points dropped in {files} files; {empty} empty scans"))
    }
}
