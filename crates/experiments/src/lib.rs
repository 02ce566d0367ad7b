//! # resdock-experiments — the pipeline behind the `resdock` CLI
//!
//! Wires the layers together and reproduces the paper's experiments (§3–4): expert
//! demonstrations → diffusion policy → per-step residual (Resi), chunk-level residual (C-Resi)
//! and PPO from scratch → Table 1 evaluations on held-out seeds → report (Table 1, Fig. 4).
//!
//! Every stage is a library function taking the resolved [`ExperimentConfig`] and a
//! [`RunDir`] and returning a typed summary; the binary (`src/main.rs`) is a thin clap layer.
//!
//! ## Seed scheme
//!
//! One master `seed`; stage `i` uses `derive_seed(seed, i)` ([`config::seed_index`]):
//! demos 1 (attempt `k` resets with `derive_seed(demo_seed, k)`), DP training 2, Resi 3,
//! C-Resi 4, scratch 5 (resdock-ppo derives its env-reset, sampling and init streams from
//! these), the DP's DDIM noise `20 + stage`. Evaluation uses two fixed blocks of consecutive
//! seeds, `[eval.seed_base, +episodes)` for Table 1 and `[eval.curve_seed_base,
//! +curve_episodes)` for the Fig. 4 points during training; they do not overlap each other
//! (checked), and every demonstration attempt's seed is checked against both. PPO's training
//! resets are 64-bit hashes: a collision with the blocks has probability < 10⁻¹².
//!
//! ```no_run
//! use resdock_experiments::{reproduce, ConfigSource, ExperimentConfig, Reporter, RunDir};
//! let cfg = ExperimentConfig::load(&ConfigSource { quick: true, ..Default::default() })?;
//! let run = RunDir::create_new(std::path::Path::new("runs"), "quick", cfg.seed)?;
//! let summary = reproduce(&cfg, &run, false, &Reporter::default())?;
//! println!("{}", summary.report.table_md);
//! # Ok::<(), resdock_experiments::ExperimentError>(())
//! ```
//!
//! ## Where things are
//!
//! - `stages/`: one file per stage (`demos`, `dp`, `ppo`, `eval`, `reproduce`);
//! - [`report`]: one file per output (`tables`, `plots`, `seeds`, `cost`, `page`);
//! - `policies`: the policies a run holds ([`load_policy`], [`load_dp`], [`chosen_checkpoint`]);
//! - `runfiles/`: each run file's writer and reader side by side; `paper`: the paper's numbers;
//! - [`replay`], [`study`], [`interrupt`]: the episode viewer, the DP factor study, Ctrl-C.
//!
//! Every item has one path: the modules above that are private re-export their public items
//! here; the public modules are not re-exported.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod bench;
mod config;
mod error;
#[cfg(feature = "lerobot")]
mod export;
pub mod interrupt;
mod paper;
mod policies;
mod policy_kind;
mod progress;
pub mod replay;
pub mod report;
mod rundir;
mod runfiles;
mod stages;
pub mod study;
pub mod sweep;
pub mod teleop;

pub use config::{
    seed_index, AblationsConfig, BudgetConfig, ConfigSource, DemosConfig, DpConfig, EvalConfig,
    ExperimentConfig, PpoStage, DEFAULT_TOML, QUICK_TOML,
};
pub use error::{write_atomic, ExperimentError, Result};
#[cfg(feature = "lerobot")]
pub use export::{export_demos_lerobot, DOCKING_TASK};
pub use paper::{PaperRow, PAPER_TABLE1};
pub use policies::{
    chosen_checkpoint, cli_train_name, load_dp, load_policy, make_venv, DpBase, LoadedPolicy,
    OffPolicyAgent,
};
pub use policy_kind::PolicyKind;
pub use progress::{Reporter, Verbosity};
pub use rundir::{
    clean_run, paper_std_run, peak_rss_mib, process_cpu_seconds, timestamp, utc_date, RunDir,
    StageClock, StageTime,
};
pub use runfiles::{read_curve_csv, read_dp_curve_csv, read_eval_csv, CurvePoint};
pub use stages::{
    check_disjoint, collect_demos, demo_stats_line, dp_curve, evaluate_policy, paper_std_ablation,
    paper_std_config, reproduce, train_dp, train_ppo, train_ppo_slot, DemoSummary, DpCurvePoint,
    DpSummary, EvalOptions, PpoSummary, ReproduceSummary,
};
pub use stages::{
    dsrl_slot_config, offpolicy_slot_dir, sac_chunk_slot_config, td3_slot_config,
    train_offpolicy_slot,
};
pub use stages::{reproduce_jobs, reproduce_plan, run_job, Job, PlannedJob};
