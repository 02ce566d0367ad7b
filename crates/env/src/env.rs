//! The single-environment trait and its step result.

use crate::{BoxSpace, Result};

/// What an env reports besides the observation and reward.
///
/// The fields every learner needs are typed here; task-specific metrics (distances, forces,
/// counters) are a typed struct `M` of the env's choosing ([`Env::Metrics`]), not a string map.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Info<M = ()> {
    /// Whether the task's success condition is met at this step (for a hold reward: the hold
    /// requirement is fulfilled and the episode terminates).
    pub success: bool,
    /// Number of `step` calls since the last reset (0 right after `reset`).
    pub episode_step: u32,
    /// Task-specific metrics.
    pub metrics: M,
}

/// A short, stable label an env's metrics give the episode they end (for example the docking
/// task's failure class, `"on_rim"`), carried into evaluation results without the learner
/// knowing the task.
///
/// Read from the metrics of an episode's **last** step. `()` and the toy envs' metrics have no
/// label (`None`).
pub trait EpisodeLabel {
    /// The label of the episode these metrics end, if any: a snake_case name, `None` when
    /// there is nothing to say (e.g. on success).
    fn episode_label(&self) -> Option<&'static str>;

    /// Named numbers the env measured over the episode these metrics end (for the docking task
    /// its contact and wrist loads), carried into evaluation results beside the label. Read
    /// from the last step's metrics; empty by default.
    fn episode_measures(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
}

impl EpisodeLabel for () {
    fn episode_label(&self) -> Option<&'static str> {
        None
    }
}

/// The result of one [`Env::step`] (Gymnasium semantics).
#[derive(Debug, Clone, PartialEq)]
pub struct Step<M = ()> {
    /// The observation after the step.
    pub obs: Vec<f32>,
    /// The reward for the transition.
    pub reward: f32,
    /// A true end of the MDP (e.g. success): learners must not bootstrap past it.
    pub terminated: bool,
    /// The episode was cut short (time limit, simulator fault): learners bootstrap with
    /// `V(obs)`. Never merged with `terminated`; both may be true only if the env says so.
    pub truncated: bool,
    /// Typed side information.
    pub info: Info<M>,
}

impl<M> Step<M> {
    /// `terminated || truncated`: the episode is over and the env needs a reset.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A finite-horizon episodic environment with Gymnasium conventions.
///
/// Observations and actions are flat `f32` slices whose lengths are the dimensions of
/// [`Env::observation_space`] and [`Env::action_space`].
///
/// Seeding: `reset(Some(seed))` re-seeds the env's random stream, so the episode that follows
/// is a pure function of `seed`; `reset(None)` continues the env's current stream (used by
/// vector envs on autoreset, so a vector env's rollouts are a pure function of its base seed).
pub trait Env {
    /// Task-specific metrics carried in [`Info::metrics`].
    type Metrics: Clone + Default + std::fmt::Debug + Send + 'static;

    /// The observation space.
    fn observation_space(&self) -> &BoxSpace;

    /// The action space.
    fn action_space(&self) -> &BoxSpace;

    /// Starts a new episode and returns its first observation.
    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info<Self::Metrics>)>;

    /// Applies one action. A wrong-length or non-finite action is an error; calling `step` after
    /// an episode ended without a reset is an error too.
    fn step(&mut self, action: &[f32]) -> Result<Step<Self::Metrics>>;
}

impl<E: Env + ?Sized> Env for Box<E> {
    type Metrics = E::Metrics;
    fn observation_space(&self) -> &BoxSpace {
        (**self).observation_space()
    }
    fn action_space(&self) -> &BoxSpace {
        (**self).action_space()
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info<Self::Metrics>)> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step<Self::Metrics>> {
        (**self).step(action)
    }
}
