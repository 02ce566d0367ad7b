//! Same-step autoreset of one env slot and the stepping state, shared by the vector envs.

use crate::{BoxSpace, Env, EnvError, EpisodeRecord, Info, Result, VecStep};

/// Whether the vector env can be stepped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum State {
    /// `reset` has not been called yet.
    Fresh,
    /// Ready to step.
    Running,
    /// An env failed during a step; only `reset` helps.
    Failed,
}

impl State {
    pub(crate) fn check(self) -> Result<()> {
        match self {
            State::Running => Ok(()),
            State::Fresh => Err(EnvError::NeedsReset {
                reason: "vector env stepped before reset",
            }),
            State::Failed => Err(EnvError::NeedsReset {
                reason: "an env failed on a previous step",
            }),
        }
    }
}

/// One env of a vector env with its running episode statistics.
#[derive(Debug, Clone)]
pub(crate) struct EnvSlot<E> {
    pub(crate) env: E,
    /// Sum of rewards of the running episode.
    episode_return: f64,
    /// Steps of the running episode.
    length: u32,
    /// The observation this slot last returned (from a reset or a step), the row an idle step
    /// repeats.
    last_obs: Vec<f32>,
}

/// What stepping one slot produced (see [`VecStep`] for the autoreset convention).
pub(crate) struct Outcome<M> {
    pub(crate) obs: Vec<f32>,
    pub(crate) reward: f32,
    pub(crate) terminated: bool,
    pub(crate) truncated: bool,
    pub(crate) info: Info<M>,
    pub(crate) episode: Option<EpisodeRecord<M>>,
}

impl<E: Env> EnvSlot<E> {
    pub(crate) fn new(env: E) -> Self {
        Self {
            env,
            episode_return: 0.0,
            length: 0,
            last_obs: Vec::new(),
        }
    }

    /// Resets the env and clears the episode statistics.
    pub(crate) fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>> {
        let (obs, _) = self.env.reset(seed)?;
        self.episode_return = 0.0;
        self.length = 0;
        self.last_obs.clone_from(&obs);
        Ok(obs)
    }

    /// Steps the env; when the episode ends, records it and resets the env (`reset(None)`, which
    /// continues the env's own random stream) within the same call.
    pub(crate) fn step(&mut self, action: &[f32]) -> Result<Outcome<E::Metrics>> {
        let step = self.env.step(action)?;
        self.episode_return += step.reward as f64;
        self.length += 1;
        if step.terminated || step.truncated {
            let record = EpisodeRecord {
                final_obs: step.obs,
                episode_return: self.episode_return,
                length: self.length,
                terminated: step.terminated,
                truncated: step.truncated,
                final_info: step.info.clone(),
            };
            let obs = self.reset(None)?;
            Ok(Outcome {
                obs,
                reward: step.reward,
                terminated: step.terminated,
                truncated: step.truncated,
                info: step.info,
                episode: Some(record),
            })
        } else {
            self.last_obs.clone_from(&step.obs);
            Ok(Outcome {
                obs: step.obs,
                reward: step.reward,
                terminated: false,
                truncated: false,
                info: step.info,
                episode: None,
            })
        }
    }
}

impl<E: Env> EnvSlot<E> {
    /// The outcome of not stepping this slot ([`VecEnv::step_masked`](crate::VecEnv::step_masked)):
    /// its last observation again, reward 0, no termination or truncation, no episode record,
    /// and an info that is not a success at the running episode's step count.
    pub(crate) fn idle(&self) -> Outcome<E::Metrics> {
        Outcome {
            obs: self.last_obs.clone(),
            reward: 0.0,
            terminated: false,
            truncated: false,
            info: Info {
                success: false,
                episode_step: self.length,
                metrics: E::Metrics::default(),
            },
            episode: None,
        }
    }
}

/// `VecEnv::reset_env` of both vector envs: resets slot `index` alone after checking the index
/// and the vector env's state, and checks the observation's length.
pub(crate) fn reset_slot<E: Env>(
    slots: &mut [EnvSlot<E>],
    state: &State,
    index: usize,
    seed: Option<u64>,
    obs_dim: usize,
) -> Result<Vec<f32>> {
    let len = slots.len();
    let slot = slots.get_mut(index).ok_or(EnvError::IndexOutOfRange {
        what: "env",
        index,
        len,
    })?;
    state.check()?;
    let obs = slot.reset(seed)?;
    crate::check_len("env observation", obs_dim, obs.len())?;
    Ok(obs)
}

/// The shared spaces of a list of envs; an error if the list is empty or the spaces differ.
pub(crate) fn common_spaces<E: Env>(envs: &[E]) -> Result<(BoxSpace, BoxSpace)> {
    let first = envs.first().ok_or_else(|| EnvError::InvalidConfig {
        key: "num_envs",
        reason: "a vector env needs at least one env, got 0".into(),
    })?;
    let (os, acts) = (
        first.observation_space().clone(),
        first.action_space().clone(),
    );
    for (i, e) in envs.iter().enumerate().skip(1) {
        if e.observation_space() != &os || e.action_space() != &acts {
            return Err(EnvError::InvalidConfig {
                key: "envs",
                reason: format!("env {i}'s observation or action space differs from env 0's"),
            });
        }
    }
    Ok((os, acts))
}

/// Validates a batch of actions `[n, D_a]`: length and finiteness (bounds are the env's business).
pub(crate) fn check_actions(space: &BoxSpace, n: usize, actions: &[f32]) -> Result<()> {
    crate::check_len("action batch", n * space.dim(), actions.len())?;
    crate::check_finite("action batch", actions)
}

/// Validates a masked batch: the mask's length, the actions' length, and the finiteness of the
/// active envs' rows (an idle env's row is not used).
pub(crate) fn check_masked_actions(
    space: &BoxSpace,
    n: usize,
    actions: &[f32],
    active: &[bool],
) -> Result<()> {
    crate::check_len("active mask", n, active.len())?;
    crate::check_len("action batch", n * space.dim(), actions.len())?;
    let d = space.dim();
    match (0..actions.len()).find(|&i| active[i / d] && !actions[i].is_finite()) {
        None => Ok(()),
        Some(index) => Err(EnvError::NonFinite {
            what: "action batch",
            index,
            value: actions[index] as f64,
        }),
    }
}

/// Collects per-env outcomes (in env order) into one flat [`VecStep`]; the first error wins.
pub(crate) fn assemble<M>(obs_dim: usize, outcomes: Vec<Result<Outcome<M>>>) -> Result<VecStep<M>> {
    let n = outcomes.len();
    let mut out = VecStep {
        obs: Vec::with_capacity(n * obs_dim),
        rewards: Vec::with_capacity(n),
        terminated: Vec::with_capacity(n),
        truncated: Vec::with_capacity(n),
        infos: Vec::with_capacity(n),
        episodes: Vec::with_capacity(n),
    };
    for o in outcomes {
        let o = o?;
        crate::check_len("env observation", obs_dim, o.obs.len())?;
        out.obs.extend_from_slice(&o.obs);
        out.rewards.push(o.reward);
        out.terminated.push(o.terminated);
        out.truncated.push(o.truncated);
        out.infos.push(o.info);
        out.episodes.push(o.episode);
    }
    Ok(out)
}
