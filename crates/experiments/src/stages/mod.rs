//! The pipeline stages, one file each: each takes the resolved config and a run directory,
//! writes its artifacts there atomically and returns a typed summary.

mod ablations;
mod demos;
mod dp;
mod eval;
mod jobs;
mod offpolicy_files;
mod offpolicy_train;
mod ppo;
mod reproduce;
mod sac_chunk;
mod td3;
#[cfg(test)]
mod tests;

pub use ablations::{paper_std_ablation, paper_std_config};
pub use demos::{check_disjoint, collect_demos, demo_stats_line, DemoSummary};
pub use dp::{dp_curve, train_dp, DpCurvePoint, DpSummary};
pub use eval::{evaluate_policy, EvalOptions};
pub use jobs::{reproduce_jobs, reproduce_plan, run_job, Job, PlannedJob};
pub use offpolicy_files::{offpolicy_slot_dir, offpolicy_timing_name};
pub use offpolicy_train::train_offpolicy_slot;
pub use ppo::{train_ppo, train_ppo_slot, PpoSummary};
pub use reproduce::{reproduce, ReproduceSummary};
pub use sac_chunk::{dsrl_slot_config, sac_chunk_slot_config};
pub use td3::td3_slot_config;
