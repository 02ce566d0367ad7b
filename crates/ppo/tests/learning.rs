//! Learning tests on the MDP layer's toy envs (CI-sized budgets, small networks).

use resdock_env::toy::{BiasedReach, BiasedReachConfig, PointReach, PointReachConfig};
use resdock_env::{ChunkPolicy, SyncVecEnv};
use resdock_ppo::{
    evaluate, train, ComposedPolicy, NetConfig, PpoConfig, ResidualMode, TrainOptions,
};

fn small(hidden: usize) -> NetConfig {
    NetConfig {
        hidden: vec![hidden, hidden],
        ..NetConfig::default()
    }
}

fn knob<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn verbose() -> Option<resdock_ppo::ProgressFn<'static>> {
    if std::env::var("PPO_VERBOSE").is_ok() {
        Some(Box::new(|m: &resdock_ppo::IterationMetrics| {
            eprintln!(
                "it {:3} steps {:7} succ {:.2} len {:.1} std {:.3} kl {:.4} clip {:.3} v {:.4} ev {:.2} mb {} sps {:.0}",
                m.iteration, m.env_steps, m.train_success_rate, m.episode_length, m.std, m.update.approx_kl, m.update.clip_fraction,
                m.update.value_loss, m.update.explained_variance, m.update.minibatch_steps, m.sps
            )
        }))
    } else {
        None
    }
}

/// PPO from scratch (no base, no demonstrations) solves PointReach: ≥ 90 % success of the
/// deterministic policy on 100 held-out seeds. Test-sized task: goal radius 0.1 m and a
/// 3-step hold (the env's defaults, 0.05 m and 5 steps, give no reward to random exploration
/// within 200k steps — measured 0 %).
#[test]
fn scratch_ppo_solves_point_reach() -> anyhow::Result<()> {
    let reach = PointReachConfig {
        goal_radius: knob("PPO_RADIUS", 0.1),
        hold_steps: knob("PPO_HOLD", 3),
        ..PointReachConfig::default()
    };
    let envs = (0..16)
        .map(|_| PointReach::new(reach.clone()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut venv = SyncVecEnv::new(envs)?;
    let cfg = PpoConfig {
        seed: 1,
        actor: NetConfig {
            output_gain: 0.01,
            ..small(64)
        },
        critic: small(64),
        num_steps: 64,
        total_env_steps: knob("PPO_STEPS", 60_000),
        gamma: 0.98,
        eval_every: 0,
        eval_seeds: (0..100).map(|s| 10_000 + s).collect(),
        ..PpoConfig::scratch()
    };
    let report = train(
        &cfg,
        &mut venv,
        None,
        TrainOptions {
            progress: verbose(),
            ..Default::default()
        },
    )?;
    let last = report.evals.last().unwrap().report.clone();
    eprintln!(
        "scratch PointReach: {:.3} {:?} after {} steps ({:.1} s)",
        last.success_rate, last.success_ci95, report.env_steps, report.wall_seconds
    );
    assert!(last.success_rate >= 0.9, "success {:.3}", last.success_rate);
    Ok(())
}

fn biased_envs(
    n: usize,
) -> anyhow::Result<(SyncVecEnv<BiasedReach>, resdock_env::toy::BiasedReachExpert)> {
    let d = BiasedReachConfig::default();
    let cfg = BiasedReachConfig {
        reach: PointReachConfig {
            goal_radius: knob("BR_RADIUS", d.reach.goal_radius),
            hold_steps: knob("BR_HOLD", d.reach.hold_steps),
            ..d.reach.clone()
        },
        bias: knob("BR_BIAS", d.bias),
        ..d
    };
    let envs = (0..n)
        .map(|_| BiasedReach::new(cfg.clone()))
        .collect::<Result<Vec<_>, _>>()?;
    let expert = envs[0].expert();
    Ok((SyncVecEnv::new(envs)?, expert))
}

/// The biased base alone succeeds on < 20 % of held-out BiasedReach episodes; a per-step
/// residual trained with PPO on top of it reaches ≥ 90 %.
///
/// Test-sized choices: α = 0.3 and log-std −0.5 (the docking defaults are 0.1 and −3). On
/// BiasedReach a correction that holds the point in the 2.5 cm goal needs an effective
/// feedback gain `α·K ≳ 2.5` against the expert's pull towards its biased goal; with α = 0.1
/// success is a cliff in `K` that PPO did not climb within 300k steps (measured: 13–18 %),
/// with α = 0.3 it reaches 100 % after ~160k steps.
#[test]
fn per_step_residual_fixes_biased_reach() -> anyhow::Result<()> {
    let n_envs: usize = knob("PPO_ENVS", 64);
    let (mut venv, mut expert) = biased_envs(n_envs)?;
    let seeds: Vec<u64> = (0..100).map(|s| 20_000 + s).collect();
    let space = resdock_env::VecEnv::action_space(&venv).clone();
    let base_alone = {
        let mut p = ComposedPolicy::new(
            None,
            Some(&mut expert as &mut dyn ChunkPolicy),
            0.1,
            8,
            &space,
            n_envs,
        )?;
        evaluate(&mut p, &mut venv, &seeds)?
    };
    eprintln!("BiasedReach base alone: {:.3}", base_alone.success_rate);
    assert!(
        base_alone.success_rate < 0.2,
        "base alone {:.3}",
        base_alone.success_rate
    );
    let cfg = PpoConfig {
        seed: 2,
        mode: ResidualMode::PerStep,
        alpha: knob("PPO_ALPHA", 0.3),
        actor: NetConfig {
            output_gain: 1e-3,
            ..small(64)
        },
        critic: small(64),
        num_steps: knob("PPO_NSTEPS", 32),
        total_env_steps: knob("PPO_STEPS", 200_000),
        gamma: knob("PPO_GAMMA", 0.98),
        exec_horizon: knob("PPO_TEXEC", 8),
        num_minibatches: knob("PPO_MB", 4),
        log_std_init: knob("PPO_LOGSTD", -0.5),
        actor_lr: knob("PPO_LR", 1e-3),
        update_epochs: knob("PPO_EPOCHS", 10),
        gae_lambda: knob("PPO_LAMBDA", 0.95),
        eval_every: 0,
        eval_seeds: seeds,
        ..PpoConfig::default()
    };
    let report = train(
        &cfg,
        &mut venv,
        Some(&mut expert),
        TrainOptions {
            progress: verbose(),
            ..Default::default()
        },
    )?;
    let last = report.evals.last().unwrap().report.clone();
    eprintln!(
        "per-step residual BiasedReach: {:.3} after {} steps ({:.1} s)",
        last.success_rate, report.env_steps, report.wall_seconds
    );
    assert!(last.success_rate >= 0.9, "success {:.3}", last.success_rate);
    // The logged residual size starts near zero (small-gain output layer) and has grown to a
    // correction that matters (the base is biased away from the goal).
    let (first, end) = (
        report.metrics.first().unwrap().residual_mean_abs,
        report.metrics.last().unwrap().residual_mean_abs,
    );
    eprintln!("residual |mu|: {first:.4} -> {end:.4}");
    assert!(first < 0.01, "initial residual |mu| {first}");
    assert!(
        end > 10.0 * first && end > 0.05,
        "final residual |mu| {end} (initial {first})"
    );
    Ok(())
}
