//! # resdock-task — the docking MDP
//!
//! The paper's task (§2.1, §2.4, §3.1, §3.2) on top of the rapier scene of `resdock-physics`:
//! a KR210 holding a 150 kg structural segment inserts its two locating pins into the bores of a
//! fixed base with 1 mm radial clearance.
//!
//! - [`DockingEnv`] implements [`resdock_env::Env`]: the 20-D observation
//!   ([`observation`](crate::observation)), the 6-D normalised end-effector pose increment
//!   ([`action`](crate::action)) converted to joint targets by damped least-squares IK, then
//!   12 physics substeps (120 Hz physics, 10 Hz control).
//! - The reward is the action-hold sparse reward (eq. 6–7): with the success predicate
//!   `C = (‖p_ee − p_goal‖ < ε_p) ∧ (∠(R_ee, R_goal) < ε_q)`, `r_t = 1` once `C` has held for
//!   `K_hold` consecutive steps, and the episode terminates; a time limit or a physics fault
//!   truncates it. Rewards and randomisation are small traits ([`Reward`],
//!   [`InitialStateSampler`]) so that ablations can swap them.
//! - The demonstrators ([`teleop`]): an [`Operator`](teleop::Operator) trait, the SpaceMouse
//!   driver, a literature-grounded [`HumanOperator`](teleop::HumanOperator) (the default) and
//!   the scripted [`TeleopExpert`] (the "clean expert" ablation); [`collect_demos`] keeps an
//!   operator's successful episodes as an [`resdock_env::EpisodeDataset`] with their
//!   statistics ([`DemoStats`](teleop::DemoStats)).
//! - [`DockingConfig`] is one TOML file (`assets/tasks/docking.toml`), embedded as the default
//!   and overridable key by key; unknown keys and out-of-range values are errors naming the key.
//!
//! ## Choices the paper leaves open (defaults, with the reason in `assets/tasks/docking.toml`)
//!
//! | what | default | why |
//! |---|---|---|
//! | ε_p | 2 mm | twice the radial clearance: inside the bores the lateral error always passes, so the test is the depth |
//! | ε_q | 0.5° | the pins limit tilt to ≈ 1° when inserted; 0.5° asks for a properly seated segment |
//! | K_hold | 10 steps (1 s) | "stable mating rather than transient contact" |
//! | time limit | 300 steps (30 s) | 3× the ~100-step demonstrations |
//! | action scale | 10 mm, 0.01 rad per step | a 300 mm approach in ≥ 30 steps; trackable by the drives |
//! | start | 150–300 mm back, ±50 mm, ±3° | the issue's pre-docking ranges |
//! | base offset | ±5 mm, ±0.5° | a base the policy must read from the observation |
//! | observation frame | goal-relative: tool pose minus / relative to the target pose | same information as the world frame (also available), but a learner need not subtract inputs of ~30× different spread to sub-mm precision; the DP did not imitate on world-frame observations |
//!
//! ```no_run
//! use resdock_env::Env;
//! use resdock_task::{DockingConfig, DockingEnv};
//! let mut env = DockingEnv::new(DockingConfig::default())?;
//! let (obs, _) = env.reset(Some(7))?;
//! assert_eq!(obs.len(), 20);
//! let step = env.step(&[0.0; 6])?;
//! assert!(!step.terminated);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod action;
pub mod admittance;
mod config;
mod demo_file;
mod demos;
mod docking_env;
mod error;
mod expert;
mod failure;
mod force;
mod ik;
pub mod observation;
mod randomization;
mod reward;
pub mod teleop;
mod toml_overlay;
pub mod wrench_sensor;

pub use config::{
    ControlConfig, DockingConfig, EpisodeConfig, ObservationConfig, ObservationFrame,
    RandomizationConfig, RewardConfig, RewardKind, SafetyConfig, DEFAULT_CONFIG_TOML,
};
pub use demo_file::{append_demo, AppendReport};
pub use demos::{
    collect_demos, expert_geometry, make_operator, replay_episode, run_operator_episode,
    DemoEpisode, DemoReport, OperatorKind, ReplayReport,
};
pub use docking_env::{DockingEnv, DockingMetrics};
pub use error::{Result, TaskError};
pub use expert::{ExpertGeometry, ExpertParams, Phase, TeleopExpert};
pub use failure::{
    EpisodeTracker, FailureClass, FailurePhase, FailureSample, FailureThresholds, PinTips,
    CONTACT_FORCE_FRACTION_OF_WEIGHT, NEAR_MOUTH_M, SUSTAINED_CONTACT_STEPS,
};
pub use force::{EpisodeForces, ForceTracker};
pub use randomization::{InitialState, InitialStateSampler, UniformPreDocking};
pub use reward::{
    ActionHoldReward, DenseReward, PoseError, Reward, RewardOutcome, SuccessPredicate,
};
pub use toml_overlay::{merge_toml, one_line};
