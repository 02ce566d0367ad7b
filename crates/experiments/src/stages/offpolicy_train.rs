//! `train-residual --learner td3 | sac-chunk | dsrl`: one entry for every off-policy stage.

use super::offpolicy_files::offpolicy_slot_dir;
use super::ppo::PpoSummary;
use crate::config::ExperimentConfig;
use crate::error::Result;
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::rundir::RunDir;

/// Trains (or, when `resume` and its summary exists, skips) the off-policy learner `p`'s seed
/// slot `slot` on the run's DP.
///
/// Errors: a policy that no off-policy stage trains; the stage's own.
pub fn train_offpolicy_slot(
    cfg: &ExperimentConfig,
    run: &RunDir,
    p: PolicyKind,
    slot: usize,
    resume: bool,
    rep: &Reporter,
) -> Result<PpoSummary> {
    let dir = offpolicy_slot_dir(run, p, slot)?;
    if resume {
        if let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) {
            if let Ok(s) = serde_json::from_str::<PpoSummary>(&text) {
                return Ok(s);
            }
        }
    }
    match p {
        PolicyKind::Td3 => super::td3::train_td3_slot(cfg, run, slot, rep),
        PolicyKind::Dsrl => super::sac_chunk::train_dsrl_slot(cfg, run, slot, rep),
        _ => super::sac_chunk::train_sac_chunk_slot(cfg, run, slot, rep),
    }
}
