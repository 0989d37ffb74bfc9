//! indicatif progress bars with one style for the whole tool. Hidden when stderr is not a terminal
//! unless GHOSTPOINT_PROGRESS=1, so logs in CI stay readable.
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let style = ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    pb.set_style(style);
    pb.set_prefix(what.to_string());
    let visible = std::env::var("GHOSTPOINT_PROGRESS").map(|v| v == "1").unwrap_or(false)
        || std::io::IsTerminal::is_terminal(&std::io::stderr());
    if !visible {
        pb.set_draw_target(ProgressDrawTarget::hidden());
    }
    pb
}
