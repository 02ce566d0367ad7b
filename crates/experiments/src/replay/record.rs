//! Running one episode and recording it.

use std::path::Path;

use resdock_env::{derive_seed, Env, EpisodeDataset, Step};
use resdock_ppo::EvalPolicy;
use resdock_task::{DockingConfig, DockingEnv, DockingMetrics};

use super::episode::{frame, ReplayEpisode, ReplayFrame, StepNumbers};
use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::policies::load_policy;
use crate::policy_kind::PolicyKind;
use crate::rundir::RunDir;

pub(super) fn a6(a: &[f32]) -> [f32; 6] {
    let mut out = [0.0; 6];
    out.copy_from_slice(&a[..6]);
    out
}

/// The next `(action, α·u)` for an observation and the steps taken so far (`None`: stop).
type ActFn<'a> = dyn FnMut(&[f32], usize) -> Result<Option<([f32; 6], [f32; 6])>> + 'a;

/// Frame 0 of an episode: `env`'s state after its reset.
pub(crate) fn reset_frame(env: &DockingEnv) -> ReplayFrame {
    frame(
        env.config(),
        env.scene_state(),
        &env.link_poses(),
        StepNumbers {
            step: 0,
            metrics: None,
            residual: [0.0; 6],
            action: [0.0; 6],
            reward: 0.0,
        },
    )
}

/// Frame `k` of an episode: `env`'s state after the step `st` that applied `action`
/// (`residual`: its `α·u`).
pub(crate) fn step_frame(
    env: &DockingEnv,
    k: usize,
    st: &Step<DockingMetrics>,
    action: [f32; 6],
    residual: [f32; 6],
) -> ReplayFrame {
    frame(
        env.config(),
        env.scene_state(),
        &env.link_poses(),
        StepNumbers {
            step: k as u32,
            metrics: Some(&st.info.metrics),
            residual,
            action,
            reward: st.reward,
        },
    )
}

/// Records the reset state, then `act(obs) -> (action, residual)` step by step until the
/// episode ends.
fn run_episode(
    env: &mut DockingEnv,
    label: String,
    policy: &str,
    seed: u64,
    obs: Vec<f32>,
    act: &mut ActFn<'_>,
    after: &mut dyn FnMut(&[f32], bool) -> Result<()>,
) -> Result<ReplayEpisode> {
    let cfg = env.config().clone();
    let mut frames = vec![reset_frame(env)];
    let mut obs = obs;
    let (mut success, mut failure) = (false, None);
    loop {
        let k = frames.len() - 1;
        let Some((action, residual)) = act(&obs, k)? else {
            break;
        };
        let st = env.step(&action)?;
        frames.push(step_frame(env, frames.len(), &st, action, residual));
        obs = st.obs;
        let done = st.terminated || st.truncated;
        after(&obs, done)?;
        if done {
            success = st.info.success;
            failure = st.info.metrics.failure;
            break;
        }
    }
    Ok(ReplayEpisode {
        label,
        policy: policy.to_string(),
        seed,
        success,
        failure: failure.map(|f| f.name().to_string()),
        failure_phase: failure
            .and_then(|f| f.phase())
            .map(|p| p.name().to_string()),
        tolerances: tolerances(&cfg),
        frames,
    })
}

pub(crate) fn tolerances(cfg: &DockingConfig) -> (f64, f64, u32) {
    (
        1e3 * cfg.reward.position_tolerance_m,
        cfg.orientation_tolerance_rad().to_degrees(),
        cfg.reward.hold_steps,
    )
}

/// One episode of `policy` from reset seed `seed` on one docking env of the run's task, built
/// as `resdock eval` builds it (`checkpoint` overrides the run's, as `--checkpoint` does): the
/// expert with its operator seed `derive_seed(seed, 0xE)`, a learned policy with the
/// evaluation's DP noise seed. See the module docs for what a frame holds.
pub fn record_policy_episode(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    seed: u64,
    checkpoint: Option<&Path>,
) -> Result<ReplayEpisode> {
    let mut env = DockingEnv::new(cfg.task.clone())?;
    let label = format!("{} · seed {seed}", policy.name());
    let (obs, _) = env.reset(Some(seed))?;
    if policy == PolicyKind::Expert {
        if checkpoint.is_some() {
            return Err(ExperimentError::ConfigRange {
                key: "checkpoint".into(),
                reason: "expert has no checkpoint (it is the run's demonstrator)".into(),
            });
        }
        let mut expert = resdock_task::make_operator(cfg.demos.operator, &cfg.demos.human, &env)?;
        expert.reset(derive_seed(seed, 0xE));
        let mut act = |o: &[f32], _k: usize| Ok(Some((a6(&expert.act(o)), [0.0; 6])));
        return run_episode(
            &mut env,
            label,
            policy.name(),
            seed,
            obs,
            &mut act,
            &mut |_, _| Ok(()),
        );
    }
    let space = env.action_space().clone();
    let mut loaded = load_policy(cfg, run, policy, checkpoint)?;
    let mut pol = loaded.composed(&space, 1)?;
    pol.reset(&obs)?;
    let pol = std::cell::RefCell::new(pol);
    let mut actions = vec![0.0f32; 6];
    let mut act = |o: &[f32], _k: usize| {
        let mut p = pol.borrow_mut();
        p.act(o, &[true], &mut actions)?;
        Ok(Some((a6(&actions), a6(&p.last_scaled_residuals()))))
    };
    let mut after = |o: &[f32], done: bool| -> Result<()> {
        pol.borrow_mut().observe(o, &[true], &[done])?;
        Ok(())
    };
    run_episode(
        &mut env,
        label,
        policy.name(),
        seed,
        obs,
        &mut act,
        &mut after,
    )
}

/// Demonstration `index` of a dataset (`collect-demos`' `demos.safetensors`), replayed open
/// loop from its recorded reset seed with its recorded actions on the run's task (with the
/// config the demos were collected with, the replay is the recording: the physics is
/// deterministic).
pub fn record_demo_episode(
    cfg: &ExperimentConfig,
    dataset: &Path,
    index: usize,
) -> Result<ReplayEpisode> {
    let ds = EpisodeDataset::load(dataset)?;
    let n = ds.num_episodes();
    if index >= n {
        return Err(ExperimentError::Replay {
            reason: format!(
                "{} has {n} demonstrations, no index {index}",
                dataset.display()
            ),
        });
    }
    let seed = ds
        .metadata()
        .get("episode_seeds")
        .and_then(|s| s.split(',').nth(index).and_then(|x| x.trim().parse().ok()))
        .ok_or_else(|| ExperimentError::Replay {
            reason: format!(
                "{} records no reset seed for demonstration {index} (metadata `episode_seeds`)",
                dataset.display()
            ),
        })?;
    let range = ds.episode_range(index)?;
    let da = ds.action_dim();
    if da != 6 {
        return Err(ExperimentError::Replay {
            reason: format!(
                "{}: actions are {da}-D, the docking task's are 6-D",
                dataset.display()
            ),
        });
    }
    let actions: Vec<[f32; 6]> = range
        .map(|t| a6(&ds.actions()[t * da..(t + 1) * da]))
        .collect();
    let mut env = DockingEnv::new(cfg.task.clone())?;
    let (obs, _) = env.reset(Some(seed))?;
    let mut act = |_: &[f32], k: usize| Ok(actions.get(k).map(|a| (*a, [0.0; 6])));
    run_episode(
        &mut env,
        format!("demo {index} · seed {seed}"),
        "demo",
        seed,
        obs,
        &mut act,
        &mut |_, _| Ok(()),
    )
}

/// An episode of the zero action (the arm holds its start pose until the time limit), recorded.
#[cfg(test)]
pub(crate) fn run_still(env: &mut DockingEnv, obs: Vec<f32>) -> Result<ReplayEpisode> {
    let mut act = |_: &[f32], _k: usize| Ok(Some(([0.0; 6], [0.0; 6])));
    run_episode(
        env,
        "still".into(),
        "still",
        0,
        obs,
        &mut act,
        &mut |_, _| Ok(()),
    )
}
