//! The benchmark's layout and options: what it runs, each regime's resolved config, where each
//! regime's run directory and its PPO-from-scratch live, and how a seed slot's evaluation is named.

use std::path::PathBuf;

use super::regimes::{Regime, REGIMES};
use crate::config::{ConfigSource, ExperimentConfig};
use crate::error::{ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::rundir::RunDir;
use crate::stages::EvalOptions;

/// The residual learners of this build, by method id (`--learners`).
pub const LEARNERS: [PolicyKind; 5] = [
    PolicyKind::Resi,
    PolicyKind::CResi,
    PolicyKind::Td3,
    PolicyKind::SacChunk,
    PolicyKind::Dsrl,
];

/// The learners named in `names` (all of them for an empty list); an unknown id is an error
/// listing the known ones.
pub fn select_learners(names: &[String]) -> Result<Vec<PolicyKind>> {
    for n in names {
        if !LEARNERS.iter().any(|l| l.name() == n) {
            return Err(ExperimentError::ConfigRange {
                key: "learners".into(),
                reason: format!(
                    "`{n}` is not a residual learner of this build (expected one of {})",
                    LEARNERS.map(|l| l.name()).join(", ")
                ),
            });
        }
    }
    Ok(LEARNERS
        .into_iter()
        .filter(|l| names.is_empty() || names.iter().any(|n| n == l.name()))
        .collect())
}

/// What the benchmark runs.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The regimes, in table order.
    pub regimes: Vec<Regime>,
    /// The residual learners.
    pub learners: Vec<PolicyKind>,
    /// Training seeds per learner and regime (seed slots `0..seeds`). Default 3.
    pub seeds: usize,
    /// Held-out episodes per final policy (Table 1's seeds). Default: the config's
    /// `eval.episodes` (1000; the quick budget's 16).
    pub episodes: Option<usize>,
    /// The `--quick` budget.
    pub quick: bool,
    /// A config file laid over the default (and the quick budget) before each overlay.
    pub config: Option<PathBuf>,
    /// The master seed (replaces the config's).
    pub seed: Option<u64>,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            regimes: REGIMES.to_vec(),
            learners: LEARNERS.to_vec(),
            seeds: 3,
            episodes: None,
            quick: false,
            config: None,
            seed: None,
        }
    }
}

/// `<run>/bench/<regime>/`.
pub fn regime_run(run: &RunDir, regime: &str) -> RunDir {
    RunDir::new(run.root().join("bench").join(regime))
}

/// The resolved config of `regime` under `opts` (see the module docs).
pub fn regime_config(regime: &Regime, opts: &BenchOptions) -> Result<ExperimentConfig> {
    let mut cfg = ExperimentConfig::load(&ConfigSource {
        quick: opts.quick,
        file: opts.config.as_deref(),
        extra: Some(regime.overlay),
        seed: opts.seed,
    })?;
    if opts.quick {
        let overlay: toml::Table =
            regime
                .overlay
                .parse()
                .map_err(|e: toml::de::Error| ExperimentError::ConfigParse {
                    origin: format!("assets/bench/{}.toml", regime.name),
                    message: e.to_string(),
                })?;
        let full = ExperimentConfig::embedded_default()?;
        let quick = ExperimentConfig::load(&ConfigSource {
            quick: true,
            ..Default::default()
        })?;
        let sets = |section: &str, key: &str| {
            overlay
                .get(section)
                .and_then(|s| s.as_table())
                .is_some_and(|s| s.contains_key(key))
        };
        let demos_ratio = quick.demos.n as f64 / full.demos.n as f64;
        if sets("demos", "n") {
            cfg.demos.n = ((cfg.demos.n as f64 * demos_ratio).round() as usize).max(1);
        }
        if let (true, Some(s)) = (sets("dp", "steps"), cfg.dp.steps) {
            let epochs_ratio = quick.dp.epochs as f64 / full.dp.epochs as f64;
            cfg.dp.steps = Some(((s as f64 * epochs_ratio * demos_ratio).ceil() as usize).max(1));
        }
    }
    cfg.budget.ppo_seeds = opts.seeds;
    if let Some(n) = opts.episodes {
        cfg.eval.episodes = n;
    }
    cfg.demos.clean_ablation = false;
    cfg.ablations.resi_paper_log_std = false;
    cfg.validate()?;
    Ok(cfg)
}

/// The seed-slot evaluation options of a learner: slot 0 is Table 1's own evaluation.
pub(crate) fn slot_options(slot: usize) -> EvalOptions {
    EvalOptions {
        seed_slot: (slot > 0).then_some(slot),
        ..Default::default()
    }
}

/// The run directory a regime's PPO from scratch lives in: its own, or `default`'s for the
/// regimes that share its scene.
pub(crate) fn scratch_home(run: &RunDir, regime: &Regime) -> RunDir {
    if regime.shares_default_scene() {
        regime_run(run, "default")
    } else {
        regime_run(run, regime.name)
    }
}

/// `bench/options.json`: the options a bench run directory was started with, so that
/// `bench --resume DIR` continues it as it was begun.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct OptionsFile {
    regimes: Vec<String>,
    learners: Vec<String>,
    seeds: usize,
    episodes: Option<usize>,
    quick: bool,
    config: Option<PathBuf>,
    seed: Option<u64>,
}

impl BenchOptions {
    /// The file a bench run directory keeps its options in.
    pub fn file(run: &RunDir) -> PathBuf {
        run.root().join("bench").join("options.json")
    }

    /// Writes the options into `run` ([`Self::file`]), or checks that the ones already there
    /// are the same (a bench run directory keeps one set of options).
    pub fn save(&self, run: &RunDir) -> Result<()> {
        let path = Self::file(run);
        let mine = self.to_file();
        if path.exists() {
            let have = Self::load(run)?;
            if have.to_file() != mine {
                return Err(ExperimentError::ConfigRange {
                    key: "bench".into(),
                    reason: format!(
                        "options differ from those in {} (continue it with `resdock bench --resume {}` alone)",
                        path.display(),
                        run.root().display()
                    ),
                });
            }
            return Ok(());
        }
        crate::error::write_json(&path, &mine)
    }

    /// The options a bench run directory was started with.
    pub fn load(run: &RunDir) -> Result<Self> {
        let path = Self::file(run);
        let text = crate::runfiles::csv::read_text(&path)?;
        let f: OptionsFile =
            serde_json::from_str(&text).map_err(|source| ExperimentError::Json {
                path: path.clone(),
                source,
            })?;
        Ok(Self {
            regimes: super::regimes::select_regimes(&f.regimes)?,
            learners: select_learners(&f.learners)?,
            seeds: f.seeds,
            episodes: f.episodes,
            quick: f.quick,
            config: f.config,
            seed: f.seed,
        })
    }

    fn to_file(&self) -> OptionsFile {
        OptionsFile {
            regimes: self.regimes.iter().map(|r| r.name.to_string()).collect(),
            learners: self.learners.iter().map(|l| l.name().to_string()).collect(),
            seeds: self.seeds,
            episodes: self.episodes,
            quick: self.quick,
            config: self.config.clone(),
            seed: self.seed,
        }
    }
}
