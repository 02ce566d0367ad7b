//! Progress bars and the one-line summary per stage, at three verbosities.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How much a stage tells on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum Verbosity {
    /// Errors only (`-q`).
    Quiet,
    /// Progress bars and one summary line per stage.
    #[default]
    Normal,
    /// Also one line per PPO iteration / DP epoch (`-v`).
    Verbose,
}

/// Hands out progress bars and prints summaries according to the verbosity.
#[derive(Debug, Clone, Copy, Default)]
pub struct Reporter {
    /// The verbosity.
    pub verbosity: Verbosity,
}

impl Reporter {
    /// A reporter at `verbosity`.
    pub fn new(verbosity: Verbosity) -> Self {
        Self { verbosity }
    }

    /// A bar of `len` units labelled `stage` (hidden when quiet or when stderr is not a terminal).
    pub fn bar(&self, len: u64, stage: &str) -> ProgressBar {
        let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
        if self.verbosity == Verbosity::Quiet {
            pb.set_draw_target(ProgressDrawTarget::hidden());
        }
        let style = ProgressStyle::with_template(
            "{prefix:>14} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar());
        pb.set_style(style);
        pb.set_prefix(stage.to_string());
        pb
    }

    /// The one-line summary of a stage.
    pub fn summary(&self, line: &str) {
        if self.verbosity >= Verbosity::Normal {
            eprintln!("{line}");
        }
    }

    /// A detail line (`-v` only), printed above any bar.
    pub fn detail(&self, pb: &ProgressBar, line: &str) {
        if self.verbosity >= Verbosity::Verbose {
            pb.suspend(|| eprintln!("{line}"));
        }
    }
}
