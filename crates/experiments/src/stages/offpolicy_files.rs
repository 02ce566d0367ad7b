//! What the off-policy stages (`train-residual --learner td3 | sac-chunk | dsrl`) share:
//! where a learner's seed slot writes, its timing row, and the files a stage writes when it
//! ends (the Fig. 4 curve, the metrics, the summary that marks it complete), in PPO's formats
//! so the report and the benchmark read every learner alike. A leaf below the stages that use
//! it; `offpolicy_train` dispatches to them.

use std::path::{Path, PathBuf};

use resdock_offpolicy::EvalPoint;

use super::ppo::PpoSummary;
use crate::config::ExperimentConfig;
use crate::error::{write_atomic, write_json, ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::rundir::{RunDir, StageClock};

/// `<learner>/` for slot 0, `<learner>/seed_<j>/` for slot `j` (the learner's method id).
///
/// Errors: a policy that no off-policy stage trains.
pub fn offpolicy_slot_dir(run: &RunDir, p: PolicyKind, slot: usize) -> Result<PathBuf> {
    let base = run.root().join(offpolicy_name(p)?);
    Ok(match slot {
        0 => base,
        j => base.join(format!("seed_{j}")),
    })
}

/// The `timings.csv` row of an off-policy stage's slot: `train-<learner>`, `train-<learner>#<j>`.
pub fn offpolicy_timing_name(p: PolicyKind, slot: usize) -> Result<String> {
    let name = offpolicy_name(p)?;
    Ok(match slot {
        0 => format!("train-{name}"),
        j => format!("train-{name}#{j}"),
    })
}

fn offpolicy_name(p: PolicyKind) -> Result<&'static str> {
    match p {
        PolicyKind::Td3 | PolicyKind::SacChunk | PolicyKind::Dsrl => Ok(p.name()),
        _ => Err(ExperimentError::ConfigRange {
            key: "learner".into(),
            reason: format!("`{}` is not trained by an off-policy learner", p.name()),
        }),
    }
}

/// What a finished off-policy stage writes, last of all its `summary.json`.
pub(crate) struct Finished<'a> {
    pub p: PolicyKind,
    pub slot: usize,
    pub dir: &'a Path,
    pub clock: StageClock,
    pub env_steps: u64,
    pub gradient_steps: u64,
    pub evals: &'a [EvalPoint],
    /// `metrics.csv`, header first.
    pub metrics_csv: String,
}

/// Writes `eval.csv` (PPO's curve columns; `iteration` counts vector-env steps),
/// `metrics.csv`, the timing row and `summary.json`, and reports the stage's line.
pub(crate) fn finish(
    cfg: &ExperimentConfig,
    run: &RunDir,
    f: Finished<'_>,
    rep: &Reporter,
) -> Result<PpoSummary> {
    let n = cfg.budget.num_envs as u64;
    let mut eval = format!("{}\n", resdock_residual::CURVE_CSV_HEADER);
    for e in f.evals {
        eval.push_str(&resdock_residual::curve_row(
            e.env_steps,
            e.env_steps / n,
            &e.report,
        ));
        eval.push('\n');
    }
    write_atomic(&f.dir.join("eval.csv"), eval.as_bytes())?;
    write_atomic(&f.dir.join("metrics.csv"), f.metrics_csv.as_bytes())?;
    let t = f.clock.read();
    let summary = PpoSummary {
        stage: f.p.name().into(),
        iterations: (f.env_steps / n) as usize,
        env_steps: f.env_steps,
        env_steps_this_call: f.env_steps,
        final_curve_success: f.evals.last().map_or(f64::NAN, |e| e.report.success_rate),
        time: t,
    };
    let name = offpolicy_timing_name(f.p, f.slot)?;
    run.record_timing(
        &name,
        &t,
        f.env_steps as f64,
        "env steps (incl. Fig. 4 evaluations)",
    )?;
    write_json(&f.dir.join("summary.json"), &summary)?;
    rep.summary(&format!(
        "{name}: {} env steps, {} gradient steps, last Fig. 4 success {:.1} %, {:.1} s ({:.0} env steps/s) → {}",
        f.env_steps,
        f.gradient_steps,
        100.0 * summary.final_curve_success,
        t.seconds,
        f.env_steps as f64 / t.seconds.max(1e-9),
        f.dir.display()
    ));
    Ok(summary)
}
