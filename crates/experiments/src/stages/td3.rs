//! `train-residual --learner td3`: the off-policy TD3 residual (resdock-offpolicy, after
//! ResFiT) on the run's frozen DP, for one seed slot.
//!
//! It writes what a PPO stage writes, where the report and the benchmark read it:
//! `td3/eval.csv` (the Fig. 4 curve, PPO's columns; `iteration` counts vector-env steps),
//! `td3/metrics.csv`, the trained agent `td3/agent.safetensors`, and `td3/summary.json` last
//! (it marks the stage complete). Seed slot `j ≥ 1` trains with `derive_seed(seed, j)` and
//! the DP noise `derive_seed(noise, j)` in `td3/seed_<j>/`, as the PPO stages' slots.
//!
//! The demonstrations fill `[td3] offline_fraction` of every minibatch (ResFiT): each demo
//! episode is replayed from its recorded reset seed with its recorded actions (the physics is
//! deterministic, so the replay is the recording, and it gives the env's own rewards and
//! terminations), the frozen DP proposes its base action along the replayed observations, and
//! each step is labelled with the residual that reproduces the demo action on top of it
//! (`resdock_offpolicy::demo_residual`, saturating at ±1 where α cannot reach).
//!
//! Resuming: a stage with its summary is complete and skipped; an interrupted one restarts
//! from its beginning (the replay buffer is not checkpointed yet).

use resdock_env::{derive_seed, ChunkPolicy, Env, EpisodeDataset, RecedingHorizon};
use resdock_offpolicy::{
    demo_residual, train_td3, NStep, ReplayBuffer, StepEnd, Td3Config, Td3Metrics, Td3Options,
};
use resdock_task::DockingEnv;

use super::offpolicy_files::{finish, offpolicy_slot_dir, offpolicy_timing_name, Finished};
use super::ppo::PpoSummary;
use crate::config::{seed_index, ExperimentConfig};
use crate::error::{write_json, Result};
use crate::policies::{load_dp, make_venv};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::rundir::{RunDir, StageClock};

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

/// The demonstrations of the run as n-step transitions of the residual MDP (module docs):
/// returns the buffer and how many demo episodes ended in success on replay.
///
/// Errors: a dataset without its episodes' reset seeds, failures of the env or the DP.
pub fn td3_demo_buffer(
    cfg: &ExperimentConfig,
    tcfg: &Td3Config,
    demos: &EpisodeDataset,
    base: &mut dyn ChunkPolicy,
) -> Result<(ReplayBuffer, usize)> {
    let seeds: Vec<u64> = demos
        .metadata()
        .get("episode_seeds")
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_default();
    if seeds.len() != demos.num_episodes() {
        return Err(crate::error::ExperimentError::ConfigRange {
            key: "demos".into(),
            reason: format!(
                "the dataset records {} reset seeds for {} episodes: its demos cannot be replayed for the TD3 demo buffer",
                seeds.len(),
                demos.num_episodes()
            ),
        });
    }
    // The replayed episodes' observations are the task's (the recorded ones are the paper's
    // 20-D; with the wrist wrench on, the replay gives the residual its 26-D observation).
    let d_o = resdock_task::observation::observation_dim(&cfg.task.observation);
    let d_a = demos.action_dim();
    let mut buf = ReplayBuffer::new(d_o, d_a, demos.num_steps().max(1))?;
    let mut env = DockingEnv::new(cfg.task.clone()).map_err(crate::policies::env_backend)?;
    let mut rh = RecedingHorizon::new(base.chunk_spec(), tcfg.exec_horizon, 1)?;
    let mut ns = NStep::new(1, tcfg.n_step, tcfg.gamma)?;
    let (mut out, mut succeeded) = (Vec::new(), 0);
    let mut b = vec![0f32; d_a];
    for (e, &seed) in seeds.iter().enumerate() {
        let (_, actions) = demos.episode(e)?;
        let (mut obs, _) = env.reset(Some(seed))?;
        rh.reset(&obs)?;
        ns.clear(0);
        for a in actions.chunks_exact(d_a) {
            rh.next_actions(base, &mut b)?;
            ns.resume(0, &obs, &b, &mut out)?;
            let u = demo_residual(a, &b, tcfg.alpha)?;
            let step = env.step(a)?;
            if step.terminated || step.truncated {
                succeeded += step.info.success as usize;
                let end = if step.terminated {
                    StepEnd::Terminated {
                        final_obs: &step.obs,
                    }
                } else {
                    StepEnd::Truncated {
                        final_obs: &step.obs,
                        final_base: &b,
                    }
                };
                ns.push(0, &obs, &b, &u, step.reward, end, &mut out)?;
                break;
            }
            ns.hold(0, &obs, &b, &u, step.reward)?;
            rh.observe(&step.obs, &[false])?;
            obs = step.obs;
        }
        // A recording that stops before its episode ended (none do: demos end in success).
        ns.clear(0);
        for t in out.drain(..) {
            buf.push(&t)?;
        }
    }
    Ok((buf, succeeded))
}

const METRICS_HEADER: &str =
    "env_steps,gradient_steps,critic_loss,actor_q,mean_abs_residual,episodes,train_success_rate,sps";

/// Trains the TD3 residual of seed slot `slot` (`train_offpolicy_slot` skips a complete one).
pub(crate) fn train_td3_slot(
    cfg: &ExperimentConfig,
    run: &RunDir,
    slot: usize,
    rep: &Reporter,
) -> Result<PpoSummary> {
    let dir = offpolicy_slot_dir(run, PolicyKind::Td3, slot)?;
    let clock = StageClock::start();
    let tcfg = td3_slot_config(cfg, slot);
    let mut base = load_dp(cfg, run, td3_dp_noise(cfg, slot))?;
    let demo_buf = if tcfg.offline_fraction > 0.0 {
        let ds = EpisodeDataset::load(&run.demos())?;
        // The DP's noise while labelling: its own stream, apart from the training rollouts'.
        let mut labeller = load_dp(cfg, run, derive_seed(td3_dp_noise(cfg, slot), 0xDE))?;
        let (buf, ok) = td3_demo_buffer(cfg, &tcfg, &ds, &mut labeller)?;
        rep.summary(&format!(
            "td3: {} demo transitions from {} demos ({ok} succeed on replay)",
            buf.len(),
            ds.num_episodes()
        ));
        Some(buf)
    } else {
        None
    };
    let mut venv = make_venv(cfg)?;
    std::fs::create_dir_all(&dir).map_err(crate::error::io_err(&dir))?;
    write_json(&dir.join("config.json"), &tcfg)?;
    let name = offpolicy_timing_name(PolicyKind::Td3, slot)?;
    let pb = rep.bar(tcfg.total_env_steps, &name);
    let pbr = &pb;
    let metrics = std::cell::RefCell::new(Vec::<Td3Metrics>::new());
    let mref = &metrics;
    let opts = Td3Options {
        demos: demo_buf.as_ref(),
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
    let mut metrics_csv = format!("{METRICS_HEADER}\n");
    for m in metrics.borrow().iter() {
        metrics_csv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            m.env_steps,
            m.gradient_steps,
            m.critic_loss,
            m.actor_q,
            m.mean_abs_residual,
            m.episodes,
            m.train_success_rate,
            m.sps
        ));
    }
    report.agent.save(&tcfg, &dir.join("agent.safetensors"))?;
    finish(
        cfg,
        run,
        Finished {
            p: PolicyKind::Td3,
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

#[cfg(test)]
mod tests {
    use super::*;
    use resdock_env::ChunkSpec;
    use resdock_task::teleop::{HumanConfig, HumanOperator};
    use resdock_task::{collect_demos, expert_geometry};

    /// A base that always proposes zero: every label is then `clip(a_demo / α, ±1)`.
    struct Zero(ChunkSpec);

    impl ChunkPolicy for Zero {
        fn chunk_spec(&self) -> ChunkSpec {
            self.0
        }
        fn predict_chunk(
            &mut self,
            _: &[f32],
            _: usize,
            chunk: &mut [f32],
        ) -> resdock_env::Result<()> {
            chunk.iter_mut().for_each(|c| *c = 0.0);
            Ok(())
        }
    }

    /// Law: the demo buffer is the recording replayed: one transition per recorded step whose
    /// observation is the recorded one, bit for bit (the replay is exact), labelled with the
    /// residual that reproduces the recorded action; each episode's last transition ends in
    /// its success (no bootstrap) with the hold reward.
    #[test]
    fn demo_buffer_is_the_replayed_recording() {
        let cfg = ExperimentConfig::embedded_default().unwrap();
        let env = DockingEnv::new(cfg.task.clone()).unwrap();
        let mut op = HumanOperator::new(HumanConfig::default(), expert_geometry(&env)).unwrap();
        let (ds, _) = collect_demos(&cfg.task, &mut op, 2, 5, |_, _| {}).unwrap();
        let tcfg = Td3Config {
            n_step: 1,
            ..cfg.td3.clone()
        };
        let mut base = Zero(cfg.dp.chunk_spec());
        let (buf, ok) = td3_demo_buffer(&cfg, &tcfg, &ds, &mut base).unwrap();
        assert_eq!(ok, 2);
        assert_eq!(buf.len(), ds.num_steps());
        let (d_o, d_a) = (ds.obs_dim(), ds.action_dim());
        for t in 0..ds.num_steps() {
            let tr = buf.get(t).unwrap();
            assert_eq!(tr.obs, &ds.obs()[t * d_o..(t + 1) * d_o], "step {t}");
            let want: Vec<f32> = ds.actions()[t * d_a..(t + 1) * d_a]
                .iter()
                .map(|a| (a / tcfg.alpha).clamp(-1.0, 1.0))
                .collect();
            assert_eq!(tr.residual, want, "step {t}");
            let last = ds.episode_ends().contains(&(t + 1));
            assert_eq!(tr.discount == 0.0, last, "step {t}");
            if last {
                assert!(tr.reward > 0.0, "the success is rewarded");
            } else {
                assert_eq!(tr.next_obs, &ds.obs()[(t + 1) * d_o..(t + 2) * d_o]);
            }
        }
        // A dataset without its reset seeds cannot be replayed: a typed error.
        let mut bare = ds.clone();
        bare.metadata_mut().remove("episode_seeds");
        assert!(td3_demo_buffer(&cfg, &tcfg, &bare, &mut base).is_err());
    }
}
