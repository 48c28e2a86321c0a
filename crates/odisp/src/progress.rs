//! Progress bars (hidden automatically when stderr is not a terminal, and by `--quiet`).

use indicatif::{ProgressBar, ProgressStyle};
use std::sync::atomic::{AtomicBool, Ordering};

static QUIET: AtomicBool = AtomicBool::new(false);

/// `odisp --quiet`: no progress bars or progress lines; results, warnings and errors stay.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

pub fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// A bar of `len` steps, or a hidden one under `--quiet`.
pub fn new_bar(len: u64) -> ProgressBar {
    if quiet() {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    }
}

pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = new_bar(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} ({per_sec}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}
