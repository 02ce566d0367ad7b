//! `train-residual --learner td3`: the off-policy TD3 residual (resdock-offpolicy, after
//! ResFiT) on the run's frozen DP, for one seed slot.
//!
//! It writes what a PPO stage writes, where the report and the benchmark read it:
//! `td3/eval.csv` (the Fig. 4 curve, PPO's columns; `iteration` counts vector-env steps),
//! `td3/metrics.csv`, the trained agent `td3/agent.safetensors`, and `td3/summary.json` last
//! (it marks the stage complete). Seed slot `j ≥ 1` trains with `derive_seed(seed, j)` and
//! the DP noise `derive_seed(noise, j)` in `td3/seed_<j>/`, as the PPO stages' slots.
//!
//! Resuming: a stage with its summary is complete and skipped; an interrupted one restarts
//! from its beginning (the replay buffer is not checkpointed yet).

use std::path::PathBuf;

use resdock_env::derive_seed;
use resdock_offpolicy::{train_td3, Td3Config, Td3Metrics, Td3Options};

use super::ppo::PpoSummary;
use crate::config::{seed_index, ExperimentConfig};
use crate::error::{write_atomic, write_json, Result};
use crate::policies::{load_dp, make_venv};
use crate::progress::Reporter;
use crate::rundir::{RunDir, StageClock};

/// The sub-directory of the TD3 stage.
pub const TD3_DIR: &str = "td3";

/// `td3/` for slot 0, `td3/seed_<j>/` for slot `j`.
pub fn td3_slot_dir(run: &RunDir, slot: usize) -> PathBuf {
    match slot {
        0 => run.root().join(TD3_DIR),
        j => run.root().join(TD3_DIR).join(format!("seed_{j}")),
    }
}

/// The TD3 config of seed slot `slot`.
pub fn td3_slot_config(cfg: &ExperimentConfig, slot: usize) -> Td3Config {
    let mut c = cfg.td3.clone();
    if slot > 0 {
        c.seed = derive_seed(c.seed, slot as u64);
    }
    c
}

/// The DDIM noise seed of the DP under the TD3 stage's slot `slot`.
pub fn td3_dp_noise(cfg: &ExperimentConfig, slot: usize) -> u64 {
    let noise = cfg.stage_seed(seed_index::DP_NOISE + seed_index::TD3);
    if slot == 0 {
        noise
    } else {
        derive_seed(noise, slot as u64)
    }
}

const EVAL_HEADER: &str =
    "env_steps,iteration,success_rate,ci_low,ci_high,avg_steps,avg_steps_success,mean_return,episodes";
const METRICS_HEADER: &str =
    "env_steps,gradient_steps,critic_loss,actor_q,mean_abs_residual,episodes,train_success_rate,sps";

/// Trains the TD3 residual of seed slot `slot` (skipped when its summary exists and `resume`).
pub fn train_td3_slot(
    cfg: &ExperimentConfig,
    run: &RunDir,
    slot: usize,
    resume: bool,
    rep: &Reporter,
) -> Result<PpoSummary> {
    let dir = td3_slot_dir(run, slot);
    if resume {
        if let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) {
            if let Ok(s) = serde_json::from_str::<PpoSummary>(&text) {
                return Ok(s);
            }
        }
    }
    let clock = StageClock::start();
    let tcfg = td3_slot_config(cfg, slot);
    let mut base = load_dp(cfg, run, td3_dp_noise(cfg, slot))?;
    let mut venv = make_venv(cfg)?;
    std::fs::create_dir_all(&dir).map_err(crate::error::io_err(&dir))?;
    write_json(&dir.join("config.json"), &tcfg)?;
    let name = match slot {
        0 => "train-td3".to_string(),
        j => format!("train-td3#{j}"),
    };
    let pb = rep.bar(tcfg.total_env_steps, &name);
    let pbr = &pb;
    let metrics = std::cell::RefCell::new(Vec::<Td3Metrics>::new());
    let mref = &metrics;
    let opts = Td3Options {
        demos: None,
        progress: Some(Box::new(move |m: &Td3Metrics| {
            pbr.set_position(m.env_steps);
            pbr.set_message(format!("{:.0} sps", m.sps));
            rep.detail(
                pbr,
                &format!(
                    "td3: steps {} grad {} critic {:.5} Q {:.4} |u| {:.3} train-success {:.3} ({} episodes)",
                    m.env_steps, m.gradient_steps, m.critic_loss, m.actor_q, m.mean_abs_residual, m.train_success_rate, m.episodes
                ),
            );
            mref.borrow_mut().push(m.clone());
        })),
    };
    let report = train_td3(&tcfg, &mut venv, &mut base, opts)?;
    pb.finish_and_clear();
    let n = cfg.budget.num_envs as u64;
    let mut eval = format!("{EVAL_HEADER}\n");
    for e in &report.evals {
        let r = &e.report;
        eval.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            e.env_steps,
            e.env_steps / n,
            r.success_rate,
            r.success_ci95.0,
            r.success_ci95.1,
            r.mean_steps_all,
            r.mean_steps_success,
            r.mean_return,
            r.episodes.len()
        ));
    }
    write_atomic(&dir.join("eval.csv"), eval.as_bytes())?;
    let mut mcsv = format!("{METRICS_HEADER}\n");
    for m in metrics.borrow().iter() {
        mcsv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            m.env_steps, m.gradient_steps, m.critic_loss, m.actor_q, m.mean_abs_residual, m.episodes, m.train_success_rate, m.sps
        ));
    }
    write_atomic(&dir.join("metrics.csv"), mcsv.as_bytes())?;
    report.agent.save(&tcfg, &dir.join("agent.safetensors"))?;
    let t = clock.read();
    let summary = PpoSummary {
        stage: TD3_DIR.into(),
        iterations: (report.env_steps / n) as usize,
        env_steps: report.env_steps,
        env_steps_this_call: report.env_steps,
        final_curve_success: report.evals.last().map_or(f64::NAN, |e| e.report.success_rate),
        time: t,
    };
    run.record_timing(&name, &t, report.env_steps as f64, "env steps (incl. Fig. 4 evaluations)")?;
    write_json(&dir.join("summary.json"), &summary)?;
    rep.summary(&format!(
        "{name}: {} env steps, {} gradient steps, last Fig. 4 success {:.1} %, {:.1} s ({:.0} env steps/s) → {}",
        report.env_steps,
        report.gradient_steps,
        100.0 * summary.final_curve_success,
        t.seconds,
        report.env_steps as f64 / t.seconds.max(1e-9),
        dir.display()
    ));
    Ok(summary)
}
