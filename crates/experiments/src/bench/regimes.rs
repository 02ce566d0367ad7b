//! The benchmark's regimes: config overlays on the embedded default, fixed before any of their
//! results existed, each in `assets/bench/<regime>.toml` with its reason as the file's leading
//! comment.

use crate::error::{ExperimentError, Result};

/// One regime of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Regime {
    /// Its name (directory, table row, `--regimes` id).
    pub name: &'static str,
    /// The TOML overlay on the embedded default (its leading comment says why).
    pub overlay: &'static str,
}

impl Regime {
    /// Why the regime is in the benchmark: the overlay's leading comment, as one paragraph.
    pub fn why(&self) -> String {
        self.overlay
            .lines()
            .take_while(|l| l.starts_with('#'))
            .map(|l| l.trim_start_matches('#').trim())
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Whether the regime changes only the demonstrations the DP learns from (not the scene):
    /// PPO from scratch, which uses no demonstrations, is then the `default` regime's.
    pub fn shares_default_scene(&self) -> bool {
        self.name.starts_with("demos-")
    }
}

macro_rules! regime {
    ($name:literal) => {
        Regime {
            name: $name,
            overlay: include_str!(concat!("../../../../assets/bench/", $name, ".toml")),
        }
    };
}

/// Every regime, in table order.
pub const REGIMES: [Regime; 7] = [
    regime!("default"),
    regime!("demos-20"),
    regime!("demos-10"),
    regime!("servo-10hz"),
    regime!("servo-5hz"),
    regime!("servo-2.5hz"),
    regime!("clearance-2mm"),
];

/// The regimes named in `names` in table order (all of them for an empty list); an unknown
/// name is an error listing the known ones.
pub fn select_regimes(names: &[String]) -> Result<Vec<Regime>> {
    for n in names {
        if !REGIMES.iter().any(|r| r.name == n) {
            return Err(ExperimentError::ConfigRange {
                key: "regimes".into(),
                reason: format!(
                    "unknown regime `{n}` (expected one of {})",
                    REGIMES.map(|r| r.name).join(", ")
                ),
            });
        }
    }
    Ok(REGIMES
        .into_iter()
        .filter(|r| names.is_empty() || names.iter().any(|n| n == r.name))
        .collect())
}
