//! Progress bars: current stage, success, episodes per second. They draw only on a
//! terminal (indicatif hides them otherwise), so logs and tests stay clean.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` training episodes labelled with `stage`.
pub fn stage_bar(stage: &str, len: usize) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    let style = ProgressStyle::with_template(
        "{prefix:>14} [{bar:30}] {pos}/{len} episodes  {msg}  {per_sec}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar.set_prefix(stage.to_string());
    bar
}

/// Shows the rolling training success on `bar` and advances it by one episode.
pub fn tick(bar: &ProgressBar, rolling_success: f64) {
    bar.set_message(format!("success {:5.1} %", 100.0 * rolling_success));
    bar.inc(1);
}
