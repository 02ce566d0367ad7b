//! The pipeline stages, one file each: each takes the resolved config and a run directory,
//! writes its artifacts there atomically and returns a typed summary.

mod demos;
mod dp;
mod eval;
mod ppo;
mod reproduce;
mod td3;
#[cfg(test)]
mod tests;

pub use demos::{check_disjoint, collect_demos, demo_stats_line, DemoSummary};
pub use dp::{dp_curve, train_dp, DpCurvePoint, DpSummary};
pub use eval::{evaluate_policy, EvalOptions};
pub use ppo::{train_ppo, train_ppo_slot, PpoSummary};
pub use reproduce::{paper_std_ablation, paper_std_config, reproduce, ReproduceSummary};
pub use td3::{td3_slot_config, td3_slot_dir, td3_timing_name, train_td3_slot, TD3_DIR};
