//! The policies a run holds, loaded as every stage and tool uses them: the run's vector env,
//! the diffusion policy (checked against the config's chunk shape and observation frame), a PPO
//! stage's checkpoint with its base, and the checkpoint a caller chose (a file or a seed slot).

use std::path::{Path, PathBuf};

use candle_core::Device;
use resdock_diffusion::DiffusionPolicy;
use resdock_env::{ChunkPolicy, Env, EnvError, ObsPrefix, ParallelVecEnv};
use resdock_ppo::ComposedPolicy;
use resdock_task::DockingEnv;

use crate::config::{seed_index, ExperimentConfig, PpoStage};
use crate::error::{ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::rundir::{clean_run, paper_std_run, RunDir};

pub(crate) fn env_backend(e: resdock_task::TaskError) -> EnvError {
    EnvError::backend(e)
}

/// The run's vector env: `budget.num_envs` docking envs stepped by `budget.threads` threads.
pub fn make_venv(cfg: &ExperimentConfig) -> Result<ParallelVecEnv<DockingEnv>> {
    venv_of(cfg, DockingEnv::new)
}

/// `budget.num_envs` envs `make(task)` of the run's task, stepped by `budget.threads` threads.
pub(crate) fn venv_of<E: Env + Send>(
    cfg: &ExperimentConfig,
    make: impl Fn(resdock_task::DockingConfig) -> resdock_task::Result<E>,
) -> Result<ParallelVecEnv<E>> {
    Ok(ParallelVecEnv::from_fn(
        cfg.budget.num_envs,
        cfg.budget.threads(),
        |_| make(cfg.task.clone()).map_err(env_backend),
    )?)
}

pub(crate) fn require(path: PathBuf, what: &'static str, hint: &str) -> Result<PathBuf> {
    if path.exists() {
        Ok(path)
    } else {
        Err(ExperimentError::MissingArtifact {
            what,
            path,
            hint: hint.into(),
        })
    }
}

/// The run's diffusion policy as the composition runs it: on the task's observation, of which
/// it sees the paper's 20-D prefix (with `[task.observation] wrench = true` the residual sees
/// the whole 26-D observation, the DP the 20-D one it learned; without, the DP itself).
pub type DpBase = ObsPrefix<DiffusionPolicy>;

/// `dp` run on the task's observation ([`DpBase`]).
fn on_task_observation(cfg: &ExperimentConfig, dp: DiffusionPolicy) -> Result<DpBase> {
    Ok(ObsPrefix::new(
        dp,
        resdock_task::observation::observation_dim(&cfg.task.observation),
    )?)
}

/// Loads the run's diffusion policy with DDIM noise seed `seed`.
pub fn load_dp(cfg: &ExperimentConfig, run: &RunDir, seed: u64) -> Result<DpBase> {
    let path = require(
        run.dp_policy(),
        "diffusion-policy checkpoint",
        "run `resdock train-dp` first",
    )?;
    load_dp_file(cfg, &path, seed)
}

/// The checkpoint data tag that records the observation frame a DP was trained on.
pub(crate) const FRAME_TAG: &str = "observation.frame";

/// `goal-relative` / `world`, as the task config spells it.
pub(crate) fn frame_name(frame: resdock_task::ObservationFrame) -> String {
    serde_json::to_value(frame)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_else(|| format!("{frame:?}"))
}

/// Loads a diffusion-policy checkpoint, checked against the config's chunk shape and, when the
/// checkpoint records it, the observation frame it was trained on (the shapes of the two frames
/// are the same, so only the tag tells them apart; checkpoints from before the tag load as
/// they are).
pub(crate) fn load_dp_file(cfg: &ExperimentConfig, path: &Path, seed: u64) -> Result<DpBase> {
    let spec = cfg.dp.chunk_spec();
    let dp = DiffusionPolicy::load(path, cfg.dp.sampler(), seed, Some(&spec), &Device::Cpu)
        .map_err(|e| match e {
            // A valid DP of another chunk shape: named with its file.
            resdock_diffusion::DiffusionError::ShapeMismatch {
                what,
                expected,
                got,
            } => ExperimentError::CheckpointMismatch {
                path: path.to_path_buf(),
                reason: format!("{what} is {got:?}, this run's is {expected:?}"),
            },
            e => e.into(),
        })?;
    let want = frame_name(cfg.task.observation.frame);
    if let Some(got) = dp.config().data_tags.get(FRAME_TAG) {
        if *got != want {
            return Err(ExperimentError::CheckpointMismatch {
                path: path.to_path_buf(),
                reason: format!("it was trained on `{got}` observations, this run's task has `[task.observation] frame = \"{want}\"`"),
            });
        }
    }
    on_task_observation(cfg, dp)
}

/// The checkpoint a caller chose for `policy`: `checkpoint` as given, or the final checkpoint
/// of PPO seed slot `seed_slot` (`seed_slot_checkpoint`), or `None` for the run's own.
/// What `eval --checkpoint / --seed-slot` evaluates and the Python binding's
/// `load_policy(checkpoint=…, seed_slot=…)` loads. Errors for both at once, and as
/// `seed_slot_checkpoint` does.
pub fn chosen_checkpoint(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    seed_slot: Option<usize>,
    checkpoint: Option<&Path>,
) -> Result<Option<PathBuf>> {
    match (seed_slot, checkpoint) {
        (Some(_), Some(_)) => Err(ExperimentError::ConfigRange {
            key: "seed-slot".into(),
            reason: "names a checkpoint itself; give it or a checkpoint, not both".into(),
        }),
        (Some(j), None) => seed_slot_checkpoint(cfg, run, policy, j).map(Some),
        (None, c) => Ok(c.map(Path::to_path_buf)),
    }
}

/// The final checkpoint of PPO seed slot `slot` of `policy`'s stage (slot 0's is the run's
/// own, the one Table 1 evaluates). Errors for a policy without seed slots, for a slot the run
/// does not have, and for one not yet trained.
pub(crate) fn seed_slot_checkpoint(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    slot: usize,
) -> Result<PathBuf> {
    let seeded = PolicyKind::OFFPOLICY.contains(&policy) || PolicyKind::SEEDED.contains(&policy);
    if !seeded {
        return Err(ExperimentError::ConfigRange {
            key: "seed-slot".into(),
            reason: format!(
                "names a training seed of {}, which is trained once (resi, c-resi, scratch, td3 and sac-chunk are trained once per seed)",
                policy.name()
            ),
        });
    }
    if slot >= cfg.budget.ppo_seeds {
        return Err(ExperimentError::ConfigRange {
            key: "seed-slot".into(),
            reason: format!(
                "is {slot}, but {} has PPO seed slots 0…{} only; add slots with `resdock reproduce --resume {} --seeds {}`",
                run.root().display(),
                cfg.budget.ppo_seeds - 1,
                run.root().display(),
                slot + 1
            ),
        });
    }
    let Some(stage) = policy.stage() else {
        return require(
            crate::stages::offpolicy_slot_dir(run, policy, slot)?.join("agent.safetensors"),
            "off-policy agent file of the seed slot",
            &format!(
                "train it with `resdock train-residual --learner {}` (slot 0) or `resdock bench`",
                policy.name()
            ),
        );
    };
    require(
        run.ppo_slot_final(stage, slot),
        "PPO checkpoint of the seed slot",
        &format!(
            "train it with `resdock reproduce --resume {}`",
            run.root().display()
        ),
    )
}

/// A trained off-policy residual.
#[derive(Debug)]
pub enum OffPolicyAgent {
    /// The per-step TD3 residual (`td3`).
    Td3(resdock_offpolicy::Td3Agent),
    /// The chunk-level SAC residual (`sac-chunk`).
    SacChunk(resdock_offpolicy::SacChunkAgent),
}

impl OffPolicyAgent {
    /// The residual as the composition sees it.
    pub fn actor(&self) -> &dyn resdock_residual::ResidualActor {
        match self {
            Self::Td3(a) => a,
            Self::SacChunk(a) => a,
        }
    }

    /// `D_o`.
    pub fn obs_dim(&self) -> usize {
        match self {
            Self::Td3(a) => a.obs_dim(),
            Self::SacChunk(a) => a.obs_dim(),
        }
    }
}

/// A trained policy of a run, loaded: the networks that [`ComposedPolicy`] composes and how.
/// What `eval` evaluates and what the Python binding's `load_policy` hands out.
#[derive(Debug)]
pub struct LoadedPolicy {
    /// The PPO checkpoint (`None` for the DP alone and for an off-policy residual).
    pub residual: Option<resdock_ppo::Checkpoint>,
    /// The off-policy residual (`td3`, `sac-chunk`).
    pub offpolicy: Option<OffPolicyAgent>,
    /// The frozen diffusion policy (`None` for PPO from scratch and for DSRL, whose DP is
    /// in `steered`).
    pub base: Option<DpBase>,
    /// DSRL: the frozen DP steered by its noise policy (the composition's base; no residual).
    pub steered: Option<resdock_offpolicy::SteeredPolicy<DpBase>>,
    /// The residual scale `α` (1 for the DP alone and for scratch).
    pub alpha: f32,
    /// The base policy's executed horizon `T_exec`.
    pub exec_horizon: usize,
}

impl LoadedPolicy {
    /// The learned residual, whichever learner trained it (`None` for the DP alone), and the
    /// base policy, borrowed at once: what [`ComposedPolicy::new`] and
    /// [`resdock_residual::ComposedState::attach`] take.
    pub fn parts(
        &mut self,
    ) -> (
        Option<&dyn resdock_residual::ResidualActor>,
        Option<&mut dyn ChunkPolicy>,
    ) {
        let residual = match (&self.residual, &self.offpolicy) {
            (Some(c), _) => Some(&c.agent as &dyn resdock_residual::ResidualActor),
            (None, Some(a)) => Some(a.actor()),
            (None, None) => None,
        };
        let base = match (&mut self.base, &mut self.steered) {
            (Some(d), _) => Some(d as &mut dyn ChunkPolicy),
            (None, Some(s)) => Some(s as &mut dyn ChunkPolicy),
            (None, None) => None,
        };
        (residual, base)
    }

    /// The composition for `num_envs` slots of an env with `action_space`.
    pub fn composed(
        &mut self,
        action_space: &resdock_env::BoxSpace,
        num_envs: usize,
    ) -> Result<ComposedPolicy<'_>> {
        let (alpha, exec_horizon) = (self.alpha, self.exec_horizon);
        let (residual, base) = self.parts();
        Ok(ComposedPolicy::new(
            residual,
            base,
            alpha,
            exec_horizon,
            action_space,
            num_envs,
        )?)
    }
}

/// Loads a run's learned policy as Table 1 evaluates it: the DP with the evaluation's noise
/// seed, the PPO checkpoint of the policy's stage (checked against the stage's mode and the
/// task's dimensions) and, for the residuals, the run's DP. `checkpoint` names another
/// checkpoint (a DP checkpoint for `dp` / `dp-clean`, a PPO checkpoint for the others).
///
/// Errors: `expert` (not a learned policy), a missing artifact (with the command that makes
/// it), a checkpoint of another mode, shape or observation frame.
pub fn load_policy(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    checkpoint: Option<&Path>,
) -> Result<LoadedPolicy> {
    let dp_seed = cfg.stage_seed(seed_index::DP_NOISE + seed_index::EVAL);
    let given = |what: &'static str| -> Result<Option<PathBuf>> {
        match checkpoint {
            Some(p) => require(p.to_path_buf(), what, "check the --checkpoint path").map(Some),
            None => Ok(None),
        }
    };
    let dp_alone = |base: DpBase| LoadedPolicy {
        residual: None,
        offpolicy: None,
        steered: None,
        base: Some(base),
        alpha: 1.0,
        exec_horizon: cfg.dp.exec_horizon,
    };
    match policy {
        PolicyKind::Expert => Err(ExperimentError::ConfigRange {
            key: "policy".into(),
            reason: "expert is the run's demonstrator, not a learned policy".into(),
        }),
        PolicyKind::Dp => Ok(dp_alone(match given("diffusion-policy checkpoint")? {
            Some(p) => load_dp_file(cfg, &p, dp_seed)?,
            None => load_dp(cfg, run, dp_seed)?,
        })),
        PolicyKind::DpClean => {
            let clean = clean_run(run);
            let ccfg = require(
                clean.config(),
                "clean-demos run",
                "run `resdock reproduce` (it trains the clean-demos DP in clean/)",
            )
            .and_then(|_| clean.load_config())?;
            Ok(dp_alone(match given("diffusion-policy checkpoint")? {
                Some(p) => load_dp_file(&ccfg, &p, dp_seed)?,
                None => load_dp(&ccfg, &clean, dp_seed)?,
            }))
        }
        PolicyKind::Dsrl => {
            let path = match given("DSRL agent file")? {
                Some(p) => p,
                None => require(
                    crate::stages::offpolicy_slot_dir(run, policy, 0)?.join("agent.safetensors"),
                    "DSRL agent file",
                    "run `resdock train-residual --learner dsrl` first",
                )?,
            };
            let (agent, dcfg) =
                resdock_offpolicy::DsrlAgent::load(&path, resdock_task::action::ACTION_DIM)?;
            let dp = load_dp(cfg, run, dp_seed)?;
            let exec_horizon = dcfg.exec_horizon;
            let steered = resdock_offpolicy::SteeredPolicy::new(dp, agent).map_err(|e| {
                ExperimentError::CheckpointMismatch {
                    path: path.clone(),
                    reason: format!("it does not fit this run's DP and task: {e}"),
                }
            })?;
            Ok(LoadedPolicy {
                residual: None,
                offpolicy: None,
                base: None,
                steered: Some(steered),
                alpha: 1.0,
                exec_horizon,
            })
        }
        PolicyKind::Td3 | PolicyKind::SacChunk => {
            let path = match given("off-policy agent file")? {
                Some(p) => p,
                None => require(
                    crate::stages::offpolicy_slot_dir(run, policy, 0)?.join("agent.safetensors"),
                    "off-policy agent file",
                    &format!(
                        "run `resdock train-residual --learner {}` first",
                        policy.name()
                    ),
                )?,
            };
            let (agent, alpha, exec_horizon) = if policy == PolicyKind::Td3 {
                let (a, c) = resdock_offpolicy::Td3Agent::load(&path)?;
                (OffPolicyAgent::Td3(a), c.alpha, c.exec_horizon)
            } else {
                let (a, c) = resdock_offpolicy::SacChunkAgent::load(&path)?;
                (OffPolicyAgent::SacChunk(a), c.alpha, c.exec_horizon)
            };
            let (d_o, d_a) = (
                resdock_task::observation::observation_dim(&cfg.task.observation),
                resdock_task::action::ACTION_DIM,
            );
            let got = (agent.obs_dim(), agent.actor().action_dim());
            if got != (d_o, d_a) {
                return Err(ExperimentError::CheckpointMismatch {
                    path,
                    reason: format!("its observation / action dimensions are {} / {}, the docking task's are {d_o} / {d_a}", got.0, got.1),
                });
            }
            Ok(LoadedPolicy {
                residual: None,
                offpolicy: Some(agent),
                steered: None,
                base: Some(load_dp(cfg, run, dp_seed)?),
                alpha,
                exec_horizon,
            })
        }
        p => {
            let stage = p.stage().expect("learned policy");
            // The paper-log-std row's checkpoint is in its sub-run; its DP is the run's own.
            let ck_run = if p == PolicyKind::ResiPaper {
                paper_std_run(run)
            } else {
                run.clone()
            };
            let hint = if p == PolicyKind::ResiPaper {
                "run `resdock reproduce` (it trains the paper-log-std residual in resi-paper/)"
                    .to_string()
            } else {
                format!("run `resdock train-{}` first", cli_train_name(stage))
            };
            let path = match given("PPO checkpoint")? {
                Some(p) => p,
                None => require(ck_run.ppo_final(stage), "PPO checkpoint", &hint)?,
            };
            let ck = resdock_ppo::Checkpoint::load(&path)?;
            check_ppo_checkpoint(cfg, stage, &ck, &path, p)?;
            let base = match stage {
                PpoStage::Scratch => None,
                _ => Some(load_dp(cfg, run, dp_seed)?),
            };
            Ok(LoadedPolicy {
                offpolicy: None,
                steered: None,
                alpha: ck.config.effective_alpha(),
                exec_horizon: ck.config.exec_horizon,
                residual: Some(ck),
                base,
            })
        }
    }
}

/// Errors unless a PPO checkpoint is of the stage's mode (a C-Resi checkpoint is not evaluated
/// as Resi) and of the docking task's dimensions.
pub(crate) fn check_ppo_checkpoint(
    cfg: &ExperimentConfig,
    stage: PpoStage,
    ck: &resdock_ppo::Checkpoint,
    path: &Path,
    policy: PolicyKind,
) -> Result<()> {
    let mode = |m: resdock_ppo::ResidualMode| {
        serde_json::to_value(m)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_else(|| format!("{m:?}"))
    };
    let mismatch = |reason: String| {
        Err(ExperimentError::CheckpointMismatch {
            path: path.to_path_buf(),
            reason,
        })
    };
    let want = cfg.ppo(stage).mode;
    if ck.config.mode != want {
        return mismatch(format!(
            "it is a `{}` PPO checkpoint, `--policy {}` needs `{}`",
            mode(ck.config.mode),
            policy.name(),
            mode(want)
        ));
    }
    let (d_o, d_a) = (
        resdock_task::observation::observation_dim(&cfg.task.observation),
        resdock_task::action::ACTION_DIM,
    );
    if (ck.agent.obs_dim(), ck.agent.action_dim()) != (d_o, d_a) {
        return mismatch(format!(
            "its observation / action dimensions are {} / {}, the docking task's are {d_o} / {d_a}",
            ck.agent.obs_dim(),
            ck.agent.action_dim()
        ));
    }
    Ok(())
}

/// The CLI spelling of a stage's training command.
pub fn cli_train_name(stage: PpoStage) -> &'static str {
    match stage {
        PpoStage::Residual => "residual --mode per-step",
        PpoStage::Chunk => "residual --mode chunk",
        PpoStage::Scratch => "scratch",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use resdock_diffusion::Trainer as DpTrainer;
    use resdock_diffusion::{MinMaxNormalizer, TrainConfig, UnetConfig};
    use resdock_env::ChunkSpec;
    use resdock_task::ObservationFrame;

    /// A small DP checkpoint of the run's chunk shape in `dir`, tagged with `tag`'s frame.
    fn write_dp(
        cfg: &ExperimentConfig,
        dir: &Path,
        tag: Option<ObservationFrame>,
        name: &str,
    ) -> PathBuf {
        let unet = UnetConfig {
            down_dims: vec![16, 32],
            n_groups: 8,
            diffusion_step_embed_dim: 16,
            ..UnetConfig::default()
        };
        let mut pcfg = cfg.dp.policy_config(
            resdock_task::observation::OBS_DIM,
            resdock_task::action::ACTION_DIM,
        );
        pcfg.unet = UnetConfig {
            input_dim: pcfg.unet.input_dim,
            global_cond_dim: pcfg.unet.global_cond_dim,
            ..unet
        };
        if let Some(f) = tag {
            pcfg.data_tags.insert(FRAME_TAG.into(), frame_name(f));
        }
        let tr = DpTrainer::new(pcfg, TrainConfig::default(), &Device::Cpu).unwrap();
        let on = MinMaxNormalizer::from_min_max(vec![-1.0; 20], vec![1.0; 20]).unwrap();
        let an = MinMaxNormalizer::from_min_max(vec![-1.0; 6], vec![1.0; 6]).unwrap();
        let path = dir.join(name);
        tr.checkpoint(on, an, 0).unwrap().save(&path).unwrap();
        path
    }

    /// With the wrist-wrench observation the run's DP runs on the 26-D task observation and
    /// sees its 20-D prefix: the same chunks, bit for bit, as the DP of the 20-D task on
    /// that prefix, whatever the wrench holds; without it the DP's contract is the paper's.
    #[test]
    fn a_dp_runs_on_the_wrench_observation_seeing_its_prefix() {
        let cfg = ExperimentConfig::embedded_default().unwrap();
        let dir = std::env::temp_dir().join(format!("resdock-dp-prefix-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = write_dp(&cfg, &dir, None, "dp.safetensors");
        let mut wcfg = cfg.clone();
        wcfg.task.observation.wrench = true;
        wcfg.validate().unwrap();
        let mut paper = load_dp_file(&cfg, &path, 5).unwrap();
        let mut wide = load_dp_file(&wcfg, &path, 5).unwrap();
        let (sp, sw) = (paper.chunk_spec(), wide.chunk_spec());
        assert_eq!(sp.obs_dim, resdock_task::observation::OBS_DIM);
        assert_eq!(sw.obs_dim, resdock_task::observation::OBS_DIM + 6);
        assert_eq!(
            sw,
            ChunkSpec {
                obs_dim: sw.obs_dim,
                ..sp
            }
        );
        let (b, t) = (2, sp.obs_horizon);
        let hist: Vec<f32> = (0..b * t * sw.obs_dim)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect();
        let prefix: Vec<f32> = hist
            .chunks_exact(sw.obs_dim)
            .flat_map(|r| r[..sp.obs_dim].to_vec())
            .collect();
        let n = b * sp.action_horizon * sp.action_dim;
        let (mut want, mut got) = (vec![0.0; n], vec![0.0; n]);
        paper.predict_chunk(&prefix, b, &mut want).unwrap();
        wide.predict_chunk(&hist, b, &mut got).unwrap();
        assert_eq!(got, want);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A DP checkpoint trained on one observation frame is refused, by name, by a run whose task
    /// uses the other; one from the same frame, and an untagged (older) one, load.
    #[test]
    fn a_dp_from_another_observation_frame_is_refused() {
        let cfg = ExperimentConfig::embedded_default().unwrap();
        assert_eq!(cfg.task.observation.frame, ObservationFrame::GoalRelative);
        let dir = std::env::temp_dir().join(format!("resdock-frame-tag-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |tag, name: &str| write_dp(&cfg, &dir, tag, name);
        let world = write(Some(ObservationFrame::World), "world.safetensors");
        let err = load_dp_file(&cfg, &world, 0).unwrap_err();
        assert!(
            matches!(err, ExperimentError::CheckpointMismatch { .. }),
            "{err}"
        );
        assert!(
            err.to_string().contains("`world`") && err.to_string().contains("goal-relative"),
            "{err}"
        );
        load_dp_file(
            &cfg,
            &write(Some(ObservationFrame::GoalRelative), "goal.safetensors"),
            0,
        )
        .unwrap();
        load_dp_file(&cfg, &write(None, "untagged.safetensors"), 0).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
