//! `train-residual --learner sac-chunk | dsrl`: the two SAC learners on the run's frozen DP,
//! for one seed slot — the chunk-level SAC residual with progressive exploration (after
//! Policy Decorator) and SAC in the DP's noise space (DSRL, the DP's weights untouched).
//!
//! Each writes what the TD3 stage writes (`<learner>/eval.csv`, `metrics.csv`,
//! `agent.safetensors`, `config.json`, and `summary.json` last); seed slot `j ≥ 1` trains
//! with `derive_seed(seed, j)` and the DP noise `derive_seed(noise, j)` in
//! `<learner>/seed_<j>/`. Both learn from their own interaction only (no demo buffer).
//! Resuming: a stage with its summary is complete and skipped; an interrupted one restarts
//! from its beginning.

use resdock_env::derive_seed;
use resdock_offpolicy::{
    train_dsrl, train_sac_chunk, DsrlConfig, DsrlOptions, SacChunkConfig, SacChunkMetrics,
    SacChunkOptions, SacChunkProgressFn,
};

use super::offpolicy_files::{finish, offpolicy_slot_dir, offpolicy_timing_name, Finished};
use super::ppo::PpoSummary;
use crate::config::{seed_index, ExperimentConfig};
use crate::error::{write_json, Result};
use crate::policies::{load_dp, make_venv};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::rundir::{RunDir, StageClock};

/// The chunk-SAC config of seed slot `slot`.
pub fn sac_chunk_slot_config(cfg: &ExperimentConfig, slot: usize) -> SacChunkConfig {
    let mut c = cfg.sac_chunk.clone();
    if slot > 0 {
        c.seed = derive_seed(c.seed, slot as u64);
    }
    c
}

/// The DSRL config of seed slot `slot`.
pub fn dsrl_slot_config(cfg: &ExperimentConfig, slot: usize) -> DsrlConfig {
    let mut c = cfg.dsrl.clone();
    if slot > 0 {
        c.seed = derive_seed(c.seed, slot as u64);
    }
    c
}

/// The DDIM noise seed of the DP under a SAC stage's slot `slot` (stage index `index`).
fn dp_noise(cfg: &ExperimentConfig, index: u64, slot: usize) -> u64 {
    let noise = cfg.stage_seed(seed_index::DP_NOISE + index);
    if slot == 0 {
        noise
    } else {
        derive_seed(noise, slot as u64)
    }
}

const METRICS_HEADER: &str = "env_steps,decisions,gradient_steps,critic_loss,actor_q,entropy_coef,mean_abs_residual,residual_on,episodes,train_success_rate,sps";

/// A progress callback that moves `pb`, logs each interval and keeps its metrics.
fn progress<'a>(
    what: &'static str,
    pb: &'a indicatif::ProgressBar,
    rep: &'a Reporter,
    metrics: &'a std::cell::RefCell<Vec<SacChunkMetrics>>,
) -> SacChunkProgressFn<'a> {
    Box::new(move |m: &SacChunkMetrics| {
        pb.set_position(m.env_steps);
        pb.set_message(format!("{:.0} sps", m.sps));
        rep.detail(
            pb,
            &format!(
                "{what}: steps {} decisions {} grad {} critic {:.5} Q {:.4} entropy-coef {:.4} |u| {:.3} on {:.2} train-success {:.3} ({} episodes)",
                m.env_steps, m.decisions, m.gradient_steps, m.critic_loss, m.actor_q, m.entropy_coef, m.mean_abs_residual, m.residual_on, m.train_success_rate, m.episodes
            ),
        );
        metrics.borrow_mut().push(m.clone());
    })
}

/// `metrics.csv` of a SAC stage.
fn metrics_csv(metrics: &[SacChunkMetrics]) -> String {
    let mut csv = format!("{METRICS_HEADER}\n");
    for m in metrics {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            m.env_steps,
            m.decisions,
            m.gradient_steps,
            m.critic_loss,
            m.actor_q,
            m.entropy_coef,
            m.mean_abs_residual,
            m.residual_on,
            m.episodes,
            m.train_success_rate,
            m.sps
        ));
    }
    csv
}

/// Trains the chunk-SAC residual of seed slot `slot` (`train_offpolicy_slot` skips a
/// complete one).
pub(crate) fn train_sac_chunk_slot(
    cfg: &ExperimentConfig,
    run: &RunDir,
    slot: usize,
    rep: &Reporter,
) -> Result<PpoSummary> {
    let p = PolicyKind::SacChunk;
    let dir = offpolicy_slot_dir(run, p, slot)?;
    let clock = StageClock::start();
    let scfg = sac_chunk_slot_config(cfg, slot);
    let mut base = load_dp(cfg, run, dp_noise(cfg, seed_index::SAC_CHUNK, slot))?;
    let mut venv = make_venv(cfg)?;
    std::fs::create_dir_all(&dir).map_err(crate::error::io_err(&dir))?;
    write_json(&dir.join("config.json"), &scfg)?;
    let pb = rep.bar(scfg.total_env_steps, &offpolicy_timing_name(p, slot)?);
    let metrics = std::cell::RefCell::new(Vec::new());
    let opts = SacChunkOptions {
        progress: Some(progress("sac-chunk", &pb, rep, &metrics)),
    };
    let report = train_sac_chunk(&scfg, &mut venv, &mut base, opts)?;
    pb.finish_and_clear();
    let metrics_csv = metrics_csv(&metrics.borrow());
    report.agent.save(&scfg, &dir.join("agent.safetensors"))?;
    finish(
        cfg,
        run,
        Finished {
            p,
            slot,
            dir: &dir,
            clock,
            env_steps: report.env_steps,
            gradient_steps: report.gradient_steps,
            evals: &report.evals,
            metrics_csv,
        },
        rep,
    )
}

/// Trains the DSRL noise policy of seed slot `slot` (`train_offpolicy_slot` skips a complete
/// one).
pub(crate) fn train_dsrl_slot(
    cfg: &ExperimentConfig,
    run: &RunDir,
    slot: usize,
    rep: &Reporter,
) -> Result<PpoSummary> {
    let p = PolicyKind::Dsrl;
    let dir = offpolicy_slot_dir(run, p, slot)?;
    let clock = StageClock::start();
    let dcfg = dsrl_slot_config(cfg, slot);
    let mut base = load_dp(cfg, run, dp_noise(cfg, seed_index::DSRL, slot))?;
    let mut venv = make_venv(cfg)?;
    std::fs::create_dir_all(&dir).map_err(crate::error::io_err(&dir))?;
    write_json(&dir.join("config.json"), &dcfg)?;
    let pb = rep.bar(dcfg.total_env_steps, &offpolicy_timing_name(p, slot)?);
    let metrics = std::cell::RefCell::new(Vec::new());
    let opts = DsrlOptions {
        progress: Some(progress("dsrl", &pb, rep, &metrics)),
    };
    let report = train_dsrl(&dcfg, &mut venv, &mut base, opts)?;
    pb.finish_and_clear();
    let metrics_csv = metrics_csv(&metrics.borrow());
    report.agent.save(&dcfg, &dir.join("agent.safetensors"))?;
    finish(
        cfg,
        run,
        Finished {
            p,
            slot,
            dir: &dir,
            clock,
            env_steps: report.env_steps,
            gradient_steps: report.gradient_steps,
            evals: &report.evals,
            metrics_csv,
        },
        rep,
    )
}
