//! # resdock-ppo — the PPO residual learner
#![warn(missing_docs)]

mod actor;
mod adam;
mod agent;
mod checkpoint;
mod compose;
mod config;
mod critic;
mod error;
mod evaluate;
mod gae;
mod loss;
mod mlp;
mod normalizer;
mod policy;
mod storage;
mod train;
mod update;

pub use actor::GaussianActor;
pub use agent::ActorCritic;
pub use checkpoint::{Checkpoint, CHECKPOINT_VERSION};
pub use compose::compose;
pub use config::{LrSchedule, NetConfig, ObsNormConfig, PpoConfig, ResidualMode};
pub use critic::Critic;
pub use error::{PpoError, Result};
pub use evaluate::{evaluate, wilson_interval, EpisodeOutcome, EvalReport};
pub use gae::{compute_gae, GaeInput};
pub use normalizer::ObsNormalizer;
pub use policy::{ComposedPolicy, EvalPolicy};
pub use storage::RolloutStorage;
pub use train::{train, EvalPoint, IterationMetrics, TrainOptions, TrainReport, Trainer};
pub use update::UpdateStats;
